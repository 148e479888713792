# Real DDD17/DDD20 raw recordings. Write manifest.csv next to them (columns: file, subset; see README).
_target_: evsteer.data.manifest.ManifestDataset
name: ddd17
root: ${oc.env:DDD17_ROOT,${paths.data_dir}/ddd17}
manifest: ${dataset.root}/manifest.csv
rotate180: false  # read every recording turned by 180 degrees (camera upside down); manifest column rotate180 overrides
