"""Running a campaign's tasks: the executors (a local process pool, Dask) and the command
lines that rerun a run. Between io and the stages: it runs whatever task function the
``campaign`` stage hands it."""
