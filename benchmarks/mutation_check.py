"""Mutation check of the loss maths: do the tests fail when a loss is wrong?

Each mutation below is a one-line change of the kind a wrong equation would be: a flipped sign, a time index
off by one, the wrong state, a dropped weight or stop-gradient. For each, on a private copy of the package
(the working tree is never touched):

1. a *probe* computes every loss of the three stages on fixed inputs under several settings (both reward
   alignments, rho = 0 / 1 / 0.4, the discount head, both shortcut forms, both plan streams) and the gradient
   norm each loss gives every module; compared with the unmutated probe this says whether the mutation changes
   a loss *value*, only a *gradient*, or *nothing* the probe sees;
2. the test selection (``tests/objectives`` and ``tests/modules`` by default, from a snapshot of ``tests/`` taken
   with the package) runs against the copy: the mutation is *caught* if some test fails.

A mutation that changes a loss value and is not caught is a hole in the tests: the script exits with status 1.
Survivors that change nothing the probe sees must be listed in ``EQUIVALENT`` with the reason they are
equivalent; an unexplained survivor also fails the check.

Run from the repository root (about 10 minutes on 2 cores; not part of CI):

    python benchmarks/mutation_check.py                      # all, report to benchmarks/results/mutation_check.txt
    python benchmarks/mutation_check.py --only lambda_bootstrap_index reward_rows_next
    python benchmarks/mutation_check.py --list
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "src" / "veorl_torchrl"
DEFAULT_TESTS = ("tests/objectives", "tests/modules")
REPORT = REPO / "benchmarks" / "results" / "mutation_check.txt"


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str  # relative to src/veorl_torchrl
    old: str  # must occur exactly once in the file
    new: str
    kind: str  # sign | time-shift | wrong-state | weight | stop-gradient | form


def _m(name, file, old, new, kind):
    return Mutation(name, file, old, new, kind)


F, AC, IM, MAC = (
    "objectives/functional.py",
    "objectives/actor_critic.py",
    "modules/imagination.py",
    "modules/actor_critic.py",
)
BA, PN, ST, TR, TS = (
    "objectives/behavior_abstraction.py",
    "objectives/plan_net.py",
    "objectives/sequence_terms.py",
    "objectives/trunk.py",
    "objectives/two_stream.py",
)

MUTATIONS: tuple[Mutation, ...] = (
    # ---------------------------------------------------------------- functional maths
    _m(
        "vq_codebook_stopgrad",
        F,
        "codebook = _safe_norm(inputs.detach() - codes)",
        "codebook = _safe_norm(inputs - codes)",
        "stop-gradient",
    ),
    _m(
        "vq_commitment_stopgrad",
        F,
        "commitment = _safe_norm(inputs - codes.detach())",
        "commitment = _safe_norm(inputs - codes)",
        "stop-gradient",
    ),
    _m("mmd_sum_to_mean", F, "return delta.pow(2).sum()", "return delta.pow(2).mean()", "weight"),
    _m(
        "mmd_sign",
        F,
        "delta = source.float().mean(0) - target.float().mean(0)",
        "delta = source.float().mean(0) + target.float().mean(0)",
        "sign",
    ),
    _m("gaussian_kl_log_sign", F, "- 1.0 - var_ratio.log()", "- 1.0 + var_ratio.log()", "sign"),
    _m(
        "kl_balance_swapped",
        F,
        "loss = (1.0 - balance) * lhs + balance * rhs",
        "loss = balance * lhs + (1.0 - balance) * rhs",
        "weight",
    ),
    _m(
        "kl_free_nats_dropped",
        F,
        "lhs = masked_mean(kl_lhs, mask).clamp_min(free_nats)",
        "lhs = masked_mean(kl_lhs, mask)",
        "weight",
    ),
    _m(
        "gaussian_nll_const_sign",
        F,
        "err = 0.5 * (target.float() - pred.float()).pow(2) + 0.5 * _LOG_2PI",
        "err = 0.5 * (target.float() - pred.float()).pow(2) - 0.5 * _LOG_2PI",
        "sign",
    ),
    _m(
        "masked_mean_all_positions",
        F,
        "return (value * mask).sum() / mask.sum().clamp_min(1.0)",
        "return (value * mask).sum() / mask.numel()",
        "weight",
    ),
    _m(
        "shortcut_change_test",
        F,
        "change[:, 1:] = indices[:, 1:] != indices[:, :-1]",
        "change[:, 1:] = indices[:, 1:] != indices[:, 1:]",
        "time-shift",
    ),
    _m(
        "shortcut_paper_frame_off_by_one",
        F,
        "torch.where(kept, change_pos + 1, 0)",
        "torch.where(kept, change_pos, 0)",
        "time-shift",
    ),
    _m(
        "shortcut_reference_last_frame",
        F,
        "frame_index = torch.where(is_last, num_transitions, next_change)",
        "frame_index = torch.where(is_last, num_transitions - 1, next_change)",
        "time-shift",
    ),
    _m("lambda_next_values_shift", F, "next_values = value[..., 1:]", "next_values = value[..., :-1]", "time-shift"),
    _m("lambda_bootstrap_index", F, "last = value[..., -1]", "last = value[..., -2]", "time-shift"),
    _m("lambda_reversed", F, "return torch.stack(targets[::-1], -1)", "return torch.stack(targets, -1)", "time-shift"),
    _m(
        "lambda_missing_lambda",
        F,
        "last = inputs[..., t] + discount[..., t] * lmbda * last",
        "last = inputs[..., t] + discount[..., t] * last",
        "weight",
    ),
    _m("feature_distance_grad_sign", F, "grad_b = diff * -scale", "grad_b = diff * scale", "sign"),
    # ---------------------------------------------------------------- stage-3 losses
    _m(
        "reward_rows_next",
        "objectives/actor_loss.py",
        'rows = slice(1, None) if self.reward_alignment == "next" else slice(None, -1)',
        'rows = slice(None, -1) if self.reward_alignment == "next" else slice(None, -1)',
        "time-shift",
    ),
    _m(
        "reward_rows_current",
        "objectives/actor_loss.py",
        'rows = slice(1, None) if self.reward_alignment == "next" else slice(None, -1)',
        'rows = slice(1, None) if self.reward_alignment == "next" else slice(1, None)',
        "time-shift",
    ),
    _m(
        "intrinsic_sign",
        "objectives/actor_loss.py",
        "intrinsic = -feature_distance(",
        "intrinsic = feature_distance(",
        "sign",
    ),
    _m(
        "intrinsic_current_shift",
        "objectives/actor_loss.py",
        "intrinsic = torch.cat([torch.zeros_like(intrinsic[:, :1]), intrinsic[:, :-1]], 1)",
        "intrinsic = torch.cat([intrinsic[:, 1:], torch.zeros_like(intrinsic[:, :1])], 1)",
        "time-shift",
    ),
    _m(
        "intrinsic_weight_sign",
        "objectives/actor_loss.py",
        "reward = task + self.omega * scaled if self.omega else task",
        "reward = task - self.omega * scaled if self.omega else task",
        "sign",
    ),
    _m(
        "discount_head_states",
        "objectives/actor_loss.py",
        'features = traj["feature"][:, 1:]',
        'features = traj["feature"][:, :-1]',
        "wrong-state",
    ),
    _m(
        "slow_values_pad_side",
        "objectives/actor_loss.py",
        "return nn.functional.pad(value, (1, 0))",
        "return nn.functional.pad(value, (0, 1))",
        "time-shift",
    ),
    _m(
        "slow_values_latent_rows",
        "objectives/actor_loss.py",
        "rows, codebook = slice(1, None), self.world_model.ban.codebook",
        "rows, codebook = slice(None, -1), self.world_model.ban.codebook",
        "wrong-state",
    ),
    _m(
        "weights_not_shifted",
        "objectives/actor_loss.py",
        "torch.cumprod(torch.cat([torch.ones_like(discount[:, :1]), discount[:, :-1]], 1), 1)",
        "torch.cumprod(discount, 1)",
        "time-shift",
    ),
    _m(
        "dynamics_weight_rho",
        "objectives/actor_loss.py",
        "objective = objective + (1.0 - self.rho) * targets",
        "objective = objective + self.rho * targets",
        "weight",
    ),
    _m(
        "advantage_sign",
        "objectives/actor_loss.py",
        "objective = objective + self.rho * log_prob * (targets - baseline).detach()",
        "objective = objective + self.rho * log_prob * (baseline - targets).detach()",
        "sign",
    ),
    _m(
        "advantage_not_detached",
        "objectives/actor_loss.py",
        "objective = objective + self.rho * log_prob * (targets - baseline).detach()",
        "objective = objective + self.rho * log_prob * (targets - baseline)",
        "stop-gradient",
    ),
    _m(
        "entropy_sign",
        "objectives/actor_loss.py",
        'terms = {"actor": -(weights * (objective + entropy_coef * entropy)).mean()}',
        'terms = {"actor": -(weights * (objective - entropy_coef * entropy)).mean()}',
        "sign",
    ),
    _m(
        "baseline_states",
        "objectives/actor_loss.py",
        "rows = slice(None, -1)\n        if weights is not None and self._online_table:",
        "rows = slice(1, None)\n        if weights is not None and self._online_table:",
        "wrong-state",
    ),
    _m(
        "log_prob_actions_shift",
        "objectives/actor_loss.py",
        'log_prob = dist.log_prob(traj["action"][:, :-1].detach())',
        'log_prob = dist.log_prob(traj["action"][:, 1:].detach())',
        "time-shift",
    ),
    _m(
        "value_loss_half",
        "objectives/value_loss.py",
        'return {"value": 0.5}',
        'return {"value": 1.0}',
        "weight",
    ),
    _m(
        "value_loss_unweighted",
        "objectives/value_loss.py",
        'terms = {"value": (weight * (value - target) ** 2).mean()}',
        'terms = {"value": ((value - target) ** 2).mean()}',
        "weight",
    ),
    # ---------------------------------------------------------------- stage-3 rollout and heads
    _m(
        "plan_root_swapped",
        IM,
        'source = trunk_state if self.plan_stream == "rerooted" else plan_state',
        'source = plan_state if self.plan_stream == "rerooted" else trunk_state',
        "wrong-state",
    ),
    _m(
        "plan_feature_of_root",
        IM,
        "plan_features.append(plan.feature(plan_state))",
        "plan_features.append(plan.feature(source))",
        "wrong-state",
    ),
    _m(
        "trunk_steps_from_plan_root",
        IM,
        "trunk_stats, trunk_state = wm.trunk.prior_step(trunk_state, action.to(feature.dtype), sample=self.sample)",
        "trunk_stats, trunk_state = wm.trunk.prior_step(source, action.to(feature.dtype), sample=self.sample)",
        "wrong-state",
    ),
    _m(
        "intrinsic_reads_trunk_twice",
        IM,
        '"next_plan_feature": next_plan_feature,',
        '"next_plan_feature": next_feature,',
        "wrong-state",
    ),
    _m(
        "actor_input_not_detached",
        "modules/codebook_tables.py",
        "out = coded_forward(actor.net, feature.detach(), index, self.actor_table, feature_weight=self.actor_weight)",
        "out = coded_forward(actor.net, feature, index, self.actor_table, feature_weight=self.actor_weight)",
        "stop-gradient",
    ),
    _m(
        "mean_intrinsic_plan_sampled",
        IM,
        "means[1].append(plan.feature((plan.mean_stoch(plan_stats), plan_state[1])))",
        "means[1].append(plan.feature(plan_state))",
        "wrong-state",
    ),
    _m(
        "mean_intrinsic_trunk_previous_state",
        IM,
        "means[0].append(wm.trunk.feature((wm.trunk.mean_stoch(trunk_stats), trunk_state[1])))",
        "means[0].append(wm.trunk.feature((wm.trunk.mean_stoch(trunk_stats), deters[-2])))",
        "time-shift",
    ),
    _m(
        "mean_keys_ignored_by_the_loss",
        "objectives/actor_loss.py",
        'means = "plan_feature_mean" in traj.keys()',
        "means = False",
        "form",
    ),
    _m(
        "categorical_mean_not_normalised",
        "modules/rssm.py",
        "return logits.float().softmax(-1).flatten(-2).to(logits.dtype)",
        "return logits.float().exp().flatten(-2).to(logits.dtype)",
        "weight",
    ),
    _m(
        "actor_std_floor_sign",
        MAC,
        "std = half * (2 * torch.sigmoid(std_raw / 2) + self.min_std)",
        "std = half * (2 * torch.sigmoid(std_raw / 2) - self.min_std)",
        "sign",
    ),
    _m(
        "latent_rows_wrong_half",
        "modules/codebook_tables.py",
        "return nn.functional.linear(codes, weight[:, weight.shape[1] - codes.shape[-1] :])",
        "return nn.functional.linear(codes, weight[:, : codes.shape[-1]])",
        "wrong-state",
    ),
    _m(
        "slow_critic_online_params",
        "objectives/target_critic.py",
        "with self.target_critic_params.to_module(self.critic, preserve_module_state=False):",
        "with self.critic_params.to_module(self.critic, preserve_module_state=False):",
        "wrong-state",
    ),
    _m(
        "target_update_every_step",
        "objectives/target_critic.py",
        "return HardUpdate(loss, value_network_update_interval=interval)",
        "return HardUpdate(loss, value_network_update_interval=1)",
        "form",
    ),
    # ---------------------------------------------------------------- stage 1 and 2
    _m(
        "ban_pair_order",
        "modules/behavior.py",
        "before, after = embed[..., :-1, :], embed[..., 1:, :]",
        "before, after = embed[..., 1:, :], embed[..., :-1, :]",
        "time-shift",
    ),
    _m("stage1_plan_embed_shift", BA, "embed=embed[:, 1:],", "embed=embed[:, :-1],", "time-shift"),
    _m("stage1_plan_pixels_shift", BA, "pixels=pixels[:, 1:],", "pixels=pixels[:, :-1],", "time-shift"),
    _m("stage1_bc_target_current", BA, "next_index = shift_left(index, 0)", "next_index = index", "time-shift"),
    _m(
        "stage1_alpha_dropped_kl",
        BA,
        'scales = {"plan_image": self.alpha, "plan_kl": self.alpha * self.kl_scale}',
        'scales = {"plan_image": self.alpha, "plan_kl": self.kl_scale}',
        "weight",
    ),
    _m(
        "stage2_bc_target_current",
        PN,
        "next_index = shift_left(action_codes, 0)",
        "next_index = action_codes",
        "time-shift",
    ),
    _m(
        "stage2_bc_mask_not_shifted",
        PN,
        "next_mask=shift_left(refined.mask & refined.action_valid, False),",
        "next_mask=refined.mask & refined.action_valid,",
        "time-shift",
    ),
    _m(
        "stage2_start_behaviour_unmasked",
        PN,
        "behavior = codebook[action_codes] * refined.action_valid[..., None].to(codebook.dtype)",
        "behavior = codebook[action_codes]",
        "wrong-state",
    ),
    _m("plan_reset_position", ST, "is_init[:, 0] = True", "is_init[:, -1] = True", "time-shift"),
    _m(
        "bc_mask_all_positions",
        ST,
        "bc = masked_mean(nll.view(batch, length), seq.next_mask)",
        "bc = masked_mean(nll.view(batch, length), seq.mask)",
        "wrong-state",
    ),
    _m(
        "trunk_reward_shift",
        TR,
        "reward = reward.reshape(features.shape[:-1])",
        "reward = reward.reshape(features.shape[:-1]).roll(-1, 1)",
        "time-shift",
    ),
    _m(
        "trunk_action_shift",
        TR,
        'return embed, wm.trunk.observe(embed, self._read(tensordict, "action").to(embed.dtype), is_init)',
        'return embed, wm.trunk.observe(embed, self._read(tensordict, "action").roll(-1, 1).to(embed.dtype), is_init)',
        "time-shift",
    ),
    _m(
        "rssm_observe_action_lag",
        "modules/rssm.py",
        "deter = self._recurrent(stoch, deter, action_proj[:, t])",
        "deter = self._recurrent(stoch, deter, action_proj[:, max(t - 1, 0)])",
        "time-shift",
    ),
    _m(
        "rssm_observe_embed_lead",
        "modules/rssm.py",
        "self.post_out(nn.functional.elu(self.post_deter(deter) + embed_proj[:, t], inplace=True))",
        "self.post_out(nn.functional.elu(self.post_deter(deter) + embed_proj[:, min(t + 1, steps - 1)], inplace=True))",
        "time-shift",
    ),
    _m(
        "rssm_reset_ignored",
        "modules/rssm.py",
        "stoch, deter = stoch * keep, deter * keep",
        "stoch, deter = stoch, deter",
        "wrong-state",
    ),
    _m(
        "quantizer_farthest_code",
        "modules/quantizer.py",
        "return dist.argmin(1).reshape(inputs.shape[:-1])",
        "return dist.argmax(1).reshape(inputs.shape[:-1])",
        "sign",
    ),
    _m(
        "stage2_mmd_domains_swapped",
        TS,
        "value = mmd(source_embed, target_embed, self.mmd_kind)",
        "value = mmd(source_embed, source_embed, self.mmd_kind)",
        "wrong-state",
    ),
)

# Survivors that are equivalent (no loss value and no gradient the losses produce changes), with the reason.
EQUIVALENT: dict[str, str] = {}


# ------------------------------------------------------------------------------------------------ the probe
def probe() -> dict[str, float]:
    """Every loss value of the three stages on fixed inputs, and each loss's gradient norm per module."""
    import torch
    from tensordict import TensorDict

    from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
    from veorl_torchrl.modules.imagination import TwoStreamImagination
    from veorl_torchrl.objectives import BehaviorAbstractionLoss, TwoStreamWorldModelLoss
    from veorl_torchrl.objectives.actor_critic import ImaginationActorLoss, ImaginationValueLoss, make_target_updater
    from veorl_torchrl.testing.tiny_models import tiny_world_model

    torch.set_num_threads(1)
    results: dict[str, float] = {}

    def record(prefix: str, out, modules: dict) -> None:
        """Each ``loss_*`` value, and the gradient norm each of them gives each module (term by term: a change
        in a small term's gradient would drown in the sum's)."""
        for key, value in out.items():
            if not key.startswith("loss_"):
                continue
            results[f"{prefix}/{key}"] = float(value.detach())
            for name, module in modules.items():
                params = [p for p in module.parameters() if p.requires_grad]
                if not value.requires_grad or not params:
                    continue
                grads = torch.autograd.grad(value, params, allow_unused=True, retain_graph=True)
                norm = math.sqrt(sum(float(g.pow(2).sum()) for g in grads if g is not None))
                results[f"{prefix}/grad/{key}/{name}"] = norm

    def pixels(gen, *shape):
        return torch.randint(0, 256, (*shape, 3, 32, 32), dtype=torch.uint8, generator=gen)

    def batch(seed: int, action_dim: int):
        gen = torch.Generator().manual_seed(seed)
        is_init = torch.zeros(2, 6, dtype=torch.bool)
        is_init[:, 0] = True
        # a window whose frames repeat in runs, so the BAN's labels change only at some transitions
        window = pixels(gen, 2, 5).repeat_interleave(torch.tensor([3, 1, 2, 1, 3]), 1)
        return TensorDict(
            {
                "target": TensorDict(
                    pixels=pixels(gen, 2, 6),
                    action=torch.rand(2, 6, action_dim, generator=gen) * 2 - 1,
                    reward=torch.randn(2, 6, generator=gen),
                    discount=(torch.rand(2, 6, generator=gen) > 0.2).float(),
                    is_init=is_init,
                    batch_size=[2, 6],
                ),
                "target_window": TensorDict(pixels=window, batch_size=[2, 10]),
                "source": TensorDict(pixels=pixels(gen, 2, 7), batch_size=[2, 7]),
            },
            batch_size=[],
        )

    def perturbed(module, seed):
        gen = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for p in module.parameters():
                p.add_(0.3 * torch.randn(p.shape, generator=gen))
        return module

    for discount_head in (False, True):
        torch.manual_seed(0)
        wm = perturbed(tiny_world_model(3, discount_head=discount_head), 1)
        parts = {"encoder": wm.encoder, "ban": wm.ban, "plan": wm.plan, "trunk": wm.trunk, "bc": wm.behavior_head}
        td = batch(0, 3)
        if not discount_head:
            del td["target", "discount"]
        torch.manual_seed(1)
        record(f"stage1/dh{discount_head}", BehaviorAbstractionLoss(wm, alpha=0.7)(td), parts)
        for form in ("paper", "reference"):
            torch.manual_seed(1)
            out = TwoStreamWorldModelLoss(wm, plan_kwargs={"form": form})(td)
            record(f"stage2/{form}/dh{discount_head}", out, {**parts, "reward": wm.reward_head})

    settings = [
        dict(rho=0.0, reward_alignment="next"),
        dict(rho=0.0, reward_alignment="current"),
        dict(rho=1.0, reward_alignment="next", use_discount_head=True, discrete=True),
        dict(rho=1.0, reward_alignment="current", use_discount_head=True, discrete=True),
        dict(rho=0.4, reward_alignment="next", use_discount_head=True, plan_stream="persistent"),
        dict(rho=0.0, reward_alignment="next", intrinsic_states="mean"),
        dict(rho=1.0, reward_alignment="current", discrete=True, intrinsic_states="mean", categorical=True),
    ]
    for i, setting in enumerate(settings):
        setting = dict(setting)
        discrete = setting.pop("discrete", False)
        plan_stream = setting.pop("plan_stream", "rerooted")
        intrinsic_states = setting.pop("intrinsic_states", "sample")
        latents = (
            {"stoch_type": "categorical", "stoch_dim": 3, "num_classes": 4} if setting.pop("categorical", 0) else {}
        )
        torch.manual_seed(0)
        action_dim = 3
        discount_head = setting.get("use_discount_head", False)
        wm = perturbed(tiny_world_model(action_dim, discount_head=discount_head, **latents), 1)
        features, code = wm.trunk.feature_dim, wm.ban.code_dim
        actor = LatentActor(
            features, code, action_dim, distribution="onehot" if discrete else "truncated_normal", units=16, layers=2
        )
        critic = LatentCritic(features, code, units=16, layers=2)
        imagination = TwoStreamImagination(
            wm, actor, horizon=4, plan_stream=plan_stream, intrinsic_states=intrinsic_states
        )
        # the slow critic: the loss's target params, a copy of the critic now, moved by HardUpdate
        loss = ImaginationActorLoss(imagination, critic, omega=0.5, entropy_coef=0.3, **setting)
        updater = make_target_updater(loss, "hard", interval=100)
        perturbed(critic, 2)  # the online critic differs from the slow one
        gen = torch.Generator().manual_seed(3)
        start = TensorDict(
            stoch=torch.randn(6, wm.trunk.stoch_size, generator=gen),
            deter=torch.randn(6, wm.trunk.deter_dim, generator=gen),
            batch_size=[6],
        )
        torch.manual_seed(4)
        out = loss(start)
        record(f"stage3/{i}/actor", out, {"actor": actor})
        for k in range(out["imagination", "target"].shape[1]):  # each target, so a reordering shows
            results[f"stage3/{i}/target{k}"] = float(out["imagination", "target"][:, k].sum())
        record(f"stage3/{i}/value", ImaginationValueLoss(critic)(out), {"critic": critic})
        for _ in range(3):  # the slow critic's schedule: no copy before the 100th step
            updater.step()
        targets = loss.target_critic_params.values(True, True)
        results[f"stage3/{i}/slow_copied"] = float(
            sum(float((a - b).detach().abs().sum()) for a, b in zip(targets, critic.parameters(), strict=True))
        )
    return results


def _effect(base: dict[str, float], mutant: dict[str, float] | None) -> str:
    if mutant is None:
        return "crash"
    for key, value in base.items():
        other = mutant.get(key, float("nan"))
        if "/grad/" in key:
            continue
        if not math.isclose(value, other, rel_tol=1e-5, abs_tol=1e-7):
            return "value"
    for key, value in base.items():
        if "/grad/" in key and not math.isclose(value, mutant.get(key, float("nan")), rel_tol=1e-5, abs_tol=1e-7):
            return "gradient"
    return "none"


# ------------------------------------------------------------------------------------------------ the driver
def _env(copy_root: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy_root / "src") + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("SDL_VIDEODRIVER", "offscreen")
    return env


def _run_probe(copy_root: Path) -> dict[str, float] | None:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    proc = subprocess.run(
        [sys.executable, __file__, "--probe", str(out)], env=_env(copy_root), capture_output=True, text=True
    )
    try:
        return json.loads(out.read_text()) if proc.returncode == 0 else None
    finally:
        out.unlink(missing_ok=True)


def _run_tests(copy_root: Path, tests: list[str], timeout: int) -> tuple[bool, str]:
    """``(passed, first failing test or reason)``."""
    cmd = [sys.executable, "-m", "pytest", *tests, "-x", "-q", "-p", "no:cacheprovider", "--no-header", "-rf", "-o",
           "addopts=", "--tb=no"]  # fmt: skip
    try:
        proc = subprocess.run(cmd, cwd=copy_root, env=_env(copy_root), capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"timed out after {timeout} s"
    failed = [line for line in proc.stdout.splitlines() if line.startswith(("FAILED", "ERROR"))]
    last = proc.stdout.strip().splitlines()[-1:] or [""]
    return proc.returncode == 0, (failed[0] if failed else last[0])[:150]


def _check_imports_come_from(copy_root: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", "import veorl_torchrl; print(veorl_torchrl.__file__)"],
        env=_env(copy_root),
        capture_output=True,
        text=True,
        check=True,
    )
    if not proc.stdout.strip().startswith(str(copy_root)):
        raise SystemExit(f"mutation_check: the package is imported from {proc.stdout.strip()}, not from the copy.")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--probe", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--only", nargs="*", help="mutation names to run (default: all)")
    parser.add_argument("--list", action="store_true", help="list the mutations and exit")
    parser.add_argument("--tests", nargs="*", default=list(DEFAULT_TESTS), help="test paths (default: %(default)s)")
    parser.add_argument("--without", nargs="*", default=[], help="test files to leave out (pytest --ignore)")
    parser.add_argument("--timeout", type=int, default=300, help="seconds per test run (default 300)")
    parser.add_argument("--report", type=Path, default=REPORT, help="where to write the report")
    args = parser.parse_args()
    if args.probe is not None:
        args.probe.write_text(json.dumps(probe()))
        return 0
    if args.list:
        for m in MUTATIONS:
            print(f"{m.name:36s} {m.kind:14s} {m.file}")
        return 0
    names = {m.name for m in MUTATIONS}
    unknown = sorted(set(args.only or ()) - names)
    if unknown:
        raise SystemExit(f"mutation_check: unknown mutation(s) {unknown}; see --list.")
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    from tqdm import tqdm

    with tempfile.TemporaryDirectory() as tmp:
        copy_root = Path(tmp)
        # a snapshot of the package, the tests and their pytest settings: edits to the working tree during the
        # run change nothing in it
        skip = shutil.ignore_patterns("__pycache__")
        package = copy_root / "src" / "veorl_torchrl"
        shutil.copytree(PACKAGE, package, ignore=skip)
        shutil.copytree(REPO / "tests", copy_root / "tests", ignore=skip)
        shutil.copytree(REPO / "configs", copy_root / "configs", ignore=skip)  # tests read the repository's configs
        shutil.copy2(REPO / "setup.cfg", copy_root / "setup.cfg")
        _check_imports_come_from(copy_root)
        for m in chosen:  # every mutation must apply to exactly one place of today's code
            count = (package / m.file).read_text().count(m.old)
            if count != 1:
                raise SystemExit(f"mutation_check: {m.name}: the line to mutate occurs {count} times in {m.file}.")
        tests = [*args.tests, *(f"--ignore={path}" for path in args.without)]
        started = time.time()
        base = _run_probe(copy_root)
        passed, why = _run_tests(copy_root, tests, args.timeout)
        if base is None or not passed:
            raise SystemExit(f"mutation_check: the unmutated code fails (probe ok: {base is not None}; tests: {why}).")
        rows = []
        for m in tqdm(chosen, desc="mutations", unit="mutation"):
            path = package / m.file
            original = path.read_text()
            path.write_text(original.replace(m.old, m.new))
            try:
                effect = _effect(base, _run_probe(copy_root))
                passed, why = _run_tests(copy_root, tests, args.timeout)
            finally:
                path.write_text(original)
            rows.append((m, effect, not passed, why))
        elapsed = time.time() - started

    lines = [
        "Mutation check of the loss maths (benchmarks/mutation_check.py)",
        f"{time.strftime('%Y-%m-%d')}: python benchmarks/{Path(__file__).name} {' '.join(sys.argv[1:])}".rstrip(),
        f"tests: {' '.join(tests)}; {len(rows)} mutations; {elapsed:.0f} s",
        "effect: what the probe sees change (value: some loss value; gradient: only a gradient; none: nothing; "
        "crash: the probe fails)",
        "",
        f"{'mutation':36s} {'kind':13s} {'file':34s} {'effect':9s} result",
    ]
    holes = []
    for m, effect, caught, why in rows:
        result = f"caught ({why})" if caught else "SURVIVED"
        if not caught:
            reason = EQUIVALENT.get(m.name)
            if effect == "none" and reason:
                result += f": equivalent, {reason}"
            else:
                holes.append(m.name)
                result += " <- a loss-changing mutation the tests miss" if effect != "none" else " <- unexplained"
        lines.append(f"{m.name:36s} {m.kind:13s} {m.file:34s} {effect:9s} {result}")
    caught_n = sum(1 for r in rows if r[2])
    changing = [r for r in rows if r[1] in ("value", "gradient", "crash")]
    lines += [
        "",
        f"caught {caught_n} / {len(rows)}; of the {len(changing)} that change a loss value or gradient, caught "
        f"{sum(1 for r in changing if r[2])}; holes: {', '.join(holes) if holes else 'none'}",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.only:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(text)
        print(f"report written to {args.report.relative_to(REPO) if args.report.is_relative_to(REPO) else args.report}")
    return 1 if holes else 0


if __name__ == "__main__":
    sys.exit(main())
