# Jobs one after the other in this process (Hydra's basic launcher).
defaults:
  - basic
  - _self_
