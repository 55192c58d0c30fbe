"""nn.Modules and TensorDictModules of VeoRL: the world model, the actor and critic, two-stream imagination."""

from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy, make_policy_env_transforms, make_policy_primer
from veorl_torchrl.modules.actor_critic import (
    LatentActor,
    LatentCritic,
    SlowCopy,
    make_latent_actor_policy,
    make_latent_value_operator,
)
from veorl_torchrl.modules.behavior import BehaviorAbstractionNet
from veorl_torchrl.modules.encoders import (
    MLP,
    ConvDecoder,
    ConvEncoder,
    MLPDecoder,
    MLPEncoder,
    preprocess_pixels,
)
from veorl_torchrl.modules.heads import BehaviorCloningHead, DiscountHead, RewardHead
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.modules.imagined_env import VeoRLImaginedEnv
from veorl_torchrl.modules.imagined_rollout import ImaginedRollout
from veorl_torchrl.modules.prior_step import (
    LatentBehaviorStep,
    PriorKeys,
    RSSMPriorStep,
    StateReward,
    TwoStreamReward,
    make_latent_module,
    make_trunk_prior_module,
    make_two_stream_prior_module,
)
from veorl_torchrl.modules.quantizer import QuantizerOutput, VectorQuantizer
from veorl_torchrl.modules.rssm import RSSM, LayerNormGRUCell, RSSMObserver
from veorl_torchrl.modules.tensordict_modules import FeatureHead, LatentBehaviorModule, make_world_model_modules
from veorl_torchrl.modules.truncated_normal import TruncatedNormal
from veorl_torchrl.modules.world_model import VeoRLWorldModel, make_rssm, make_world_model

__all__ = [
    "BehaviorAbstractionNet",
    "BehaviorCloningHead",
    "ConvDecoder",
    "ConvEncoder",
    "DiscountHead",
    "FeatureHead",
    "ImaginedRollout",
    "LatentActor",
    "LatentBehaviorModule",
    "LatentBehaviorStep",
    "LatentCritic",
    "LayerNormGRUCell",
    "MLP",
    "MLPDecoder",
    "MLPEncoder",
    "PriorKeys",
    "QuantizerOutput",
    "RSSM",
    "RSSMObserver",
    "RSSMPriorStep",
    "RewardHead",
    "SlowCopy",
    "StateReward",
    "TruncatedNormal",
    "TwoStreamImagination",
    "TwoStreamReward",
    "VectorQuantizer",
    "VeoRLActingPolicy",
    "VeoRLImaginedEnv",
    "VeoRLWorldModel",
    "make_latent_actor_policy",
    "make_latent_module",
    "make_latent_value_operator",
    "make_policy_env_transforms",
    "make_policy_primer",
    "make_rssm",
    "make_trunk_prior_module",
    "make_two_stream_prior_module",
    "make_world_model",
    "make_world_model_modules",
    "preprocess_pixels",
]
