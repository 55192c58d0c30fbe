# logger backend: tensorboard (tensorboard and wandb need their packages installed)
backend: tensorboard
interval: 10
progress: true
project: veorl
