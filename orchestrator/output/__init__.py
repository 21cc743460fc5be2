"""What a run leaves on disk: result files (CSV, MAT, Parquet, JSON) written atomically or streamed
while the run goes, run folders swapped in whole, figures, and SSP parameter sets.
Imports `config`, `sim`, `model` and the base modules."""
