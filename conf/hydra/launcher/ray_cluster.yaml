# hydra/launcher=ray_cluster: the jobs as tasks of a running Ray cluster, e.g.
# `hydra/launcher=ray_cluster hydra.launcher.ray.init.address=HEAD:6379 hydra.launcher.ray.remote.num_gpus=1`.
# The plugin's `ray` launcher sets object_store_memory for the local Ray it starts, which ray.init refuses when it
# connects to a cluster ("When connecting to an existing cluster, object_store_memory must not be provided").
defaults:
  - ray

ray:
  init:
    address: ???            # the head's GCS address, host:port (`ray start --head --port=PORT`)
    object_store_memory: null
