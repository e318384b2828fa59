"""Reading the world: C3D, force plates, OpenSim files, RAW folders and URLs, a lab's files."""
