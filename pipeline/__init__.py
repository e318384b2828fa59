"""gaitware: a digital-human gait database (Kagami & Kuffner, Digital Human Modeling on
Bipedal Locomotion Function, AIST)."""
__version__ = "0.1.0"
# set (to 1) in the environment where gaitware itself limited BLAS's and Arrow's threads to one a
# process for a run's workers (cli.limit_blas_threads); a process with no worker at work may take
# the cores back (store.catalog's compactions)
LIMITED_THREADS = "GAITWARE_LIMITED_THREADS"
