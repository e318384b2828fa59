"""Physics replay: the MJCF model and MuJoCo runs, and why a walk fell."""
