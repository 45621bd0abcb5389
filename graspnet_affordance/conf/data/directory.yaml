# A format-v1 data set on disk: graspnet-affordance data=directory data.root=PATH
source: directory
root: ???
