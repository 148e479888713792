# Any dataset described by a manifest: dataset.manifest=/path/to/manifest.csv
name: custom
kind: manifest
manifest: ???
root: ${oc.select:dataset.manifest,.}
