# graspnet-affordance: the main job's configuration. Override any key on the command line,
# e.g. `graspnet-affordance task=describe data=directory data.root=/path/to/set`.
defaults:
  - base_config
  - trainer: default
  - data: synthetic
  - task: pipeline
  - preset: null
  - _self_

seed: 0

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: graspnet-affordance  # the log file's name and the job's in a launcher (Hydra would take the module's: cli)
    chdir: false
