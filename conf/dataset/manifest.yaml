# Any dataset described by a manifest: dataset.manifest=/path/to/manifest.csv
_target_: evsteer.data.manifest.ManifestDataset
name: custom
manifest: ???
root: ${oc.select:dataset.manifest,.}
rotate180: false  # read every recording turned by 180 degrees (camera upside down); manifest column rotate180 overrides
