# logger backend: wandb (tensorboard and wandb need their packages installed)
backend: wandb
interval: 10
progress: true
project: veorl
