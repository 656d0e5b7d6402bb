"""One driver over one time grid: the steps of a run, with observers for what is written
(forces, fields, embedded series, checkpoints, progress, pacing, a live feed) and the
summary it ends with."""
