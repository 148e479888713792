# Any dataset described by a manifest: dataset.manifest=/path/to/manifest.csv
_target_: evsteer.data.manifest.ManifestDataset
name: custom
manifest: ???
root: ${oc.select:dataset.manifest,.}
