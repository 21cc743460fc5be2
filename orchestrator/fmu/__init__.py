"""The plant FMU as a file: building it from `fmu_src/` (generated model descriptions, CMake,
packaging for each platform), reading its model description, and plant FMUs built by other tools.
Imports `model` and the base modules."""
