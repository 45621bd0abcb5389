# Jobs on a SLURM cluster (submitit; pip install -e ".[slurm]"):
#   graspnet-affordance -m hydra/launcher=slurm hydra.launcher.partition=NAME data.fold='range(10)'
defaults:
  - submitit_slurm
  - _self_
timeout_min: 60
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
