"""The pipeline's stages (I/O shells over core/), one module per stage, and the runner they share."""
