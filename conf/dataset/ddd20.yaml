# The 30 DDD20 recordings of Hu et al., ITSC 2020 (15 night, 15 day; repository duguyue100/ddd20-itsc20,
# scripts/ddd17_data_processor.py): conf/dataset/ddd20.csv lists them with their frame cuts, in seconds (their cuts
# count 100 ms frames, doubled for their 50 ms exports: cut_start_s = 0.1 x their first number), and rotate180 = 1
# for each (their code turns every frame by 180 degrees: the camera was mounted upside down that summer).
# Point dataset.root (or DDD20_ROOT) at the folder holding the raw rec*.hdf5 files (in subfolders too).
_target_: evsteer.data.manifest.ManifestDataset
name: ddd20
root: ${oc.env:DDD20_ROOT,${paths.data_dir}/ddd20}
manifest: pkg://evsteer.conf/dataset/ddd20.csv
recordings: ${dataset.root}
rotate180: false  # for rows whose rotate180 is empty (none in ddd20.csv)
