# logger backend: none (tensorboard and wandb need their packages installed)
backend: none
interval: 10
progress: true
project: veorl
