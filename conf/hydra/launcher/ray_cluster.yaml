# hydra/launcher=ray_cluster: the jobs as tasks of a running Ray cluster, whose head is at $RAY_ADDRESS (Ray's own
# variable, host:port) or hydra.launcher.ray.init.address; +hydra.launcher.ray.remote.num_gpus=1 pins a GPU per
# job.
# The plugin's `ray` launcher sets object_store_memory for the local Ray it starts, which ray.init refuses when it
# connects to a cluster ("When connecting to an existing cluster, object_store_memory must not be provided").
defaults:
  - ray

ray:
  init:
    address: ${oc.env:RAY_ADDRESS,auto}  # auto: the cluster this machine belongs to (`ray start` ran here)
    object_store_memory: null
