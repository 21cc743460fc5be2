"""What the plant is, as data and equations: the FMU's variable table (`fmu_src/variables.toml`),
the parameter sets (`models/*.toml`), the contract's equations in Python and the linear design
model. Imports only the package's base modules (errors, paths, _toml)."""
