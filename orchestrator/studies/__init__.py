"""Running a study: many runs on a local process pool or on Dask, in lockstep groups, streamed to
disk and resumable, and the study's summary and figures. Imports every layer below it."""
