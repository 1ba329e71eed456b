# One Ray task per cell (needs the 'ray' extra, which `make install` installs).
# init.address: host:port of a running cluster's head (`ray start --head` prints it), `auto` for the
# one this machine belongs to, null to start a local Ray for the sweep.
# Extends the hydra-ray-launcher plugin's `ray` config; this file must not be named ray.yaml, or its
# defaults entry would name the file itself instead of the plugin's config.
defaults:
  - ray
ray:
  init:
    address: null
    # The plugin would set 75 MB here, which ray.init refuses when it joins a running cluster.
    object_store_memory: null
    # Ray workers get the environment of the `ray start` that started their node, not the sweep's:
    # hand them the sweep's tracking store, or each cell would log to its own default store.
    runtime_env:
      env_vars:
        MLFLOW_TRACKING_URI: ${tracking.uri}
  remote:
    num_cpus: 1
    num_gpus: 0
