"""The experiments of the paper's Section III: the closed-loop runner and its sensors,
master trajectories, metrics, Table II, pose evaluation (Fig. 7), open-loop plant sweeps,
presets, and oracle bounds (:mod:`.bounds`)."""
