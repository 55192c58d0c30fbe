# @package _global_
# highway-env at night: the online finetuning target of the highway (CARLA) offline-to-online pair, standing in
# for the paper's CARLA night mode (pretrain on day-mode data, env=highway; finetune at night). Same road, traffic,
# dynamics and reward as env/highway.yaml; only the frames change: look=night passes them through the source
# scenes' night transform (veorl_torchrl.envs.frame_transforms.night: gamma 2 darkening x 0.6, a blue tint and
# sensor noise). env.name stays `highway`, so give a night run its own run_dir / data.target_dir.
defaults:
  - highway
  - _self_

env:
  kwargs:
    look: night
