# TorchRL's CSVLogger under <run_dir>/logs
backend: csv
interval: 10
progress: true
project: veorl
