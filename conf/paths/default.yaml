# Where things go. Everything below root_dir/data, cache and outputs is regenerable and git-ignored.
root_dir: ${project_root:}   # the workspace: $EVSTEER_ROOT, else the checkout you run in, else the current folder
data_dir: ${paths.root_dir}/data
cache_dir: ${paths.data_dir}/cache
output_dir: ${hydra:runtime.output_dir}
results_dir: ${paths.root_dir}/results   # tables and figures written by evsteer-reproduce / evsteer-table
