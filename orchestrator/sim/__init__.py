"""Running a closed loop: the master (the sampled-data loop), its compiled affine map and the
native kernel (`native/`, C), the plant handle (any co-simulation FMU), the monolithic scipy
reference, and the metrics of a run. Imports `blocks`, `controller`, `fmu`, `model` and the base
modules; knows nothing of scenario files or result files."""
