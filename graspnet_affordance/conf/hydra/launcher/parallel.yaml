# Jobs in parallel on this machine (joblib): graspnet-affordance -m hydra/launcher=parallel ...
defaults:
  - joblib
  - _self_
n_jobs: 2
