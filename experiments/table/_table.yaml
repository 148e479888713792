# @package _global_
# What every paper table (experiments/table/, the Hydra `table` group) shares: a multirun of one job per cell and
# seed, whose runs tag themselves with the table's name, row, column and sweep. A table sets the keys marked ???
# and its grid (hydra.sweeper.params). `evsteer-reproduce tableN` runs the sweep and writes results/tableN.md;
# `evsteer-train table=tableN` runs the sweep alone; any override passes through.
hydra:
  mode: MULTIRUN

table:
  name: ???
  sweep_id: ${table.name}-${basename:${hydra:sweep.dir}}  # one id per multirun; evsteer-reproduce sets its own
  title: ???
  row: ???         # what each run resolves to tag its row, e.g. ${model.name}
  column: ???      # ... and its column
  row_header: ???
  rows: ???        # [{key, label[, input]}] in the paper's order; a key is a value of `row`
  columns: ???     # [{key, label}]; a key is a value of `column`
  paper: ???       # [EVA, RMSE in degrees] per row and column key, from the paper's table
