"""gaitware: a digital-human gait database (Kagami & Kuffner, Digital Human Modeling on
Bipedal Locomotion Function, AIST)."""
__version__ = "0.1.0"
