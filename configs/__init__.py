"""The scenario and training files (YAML), installed as the package ``stlcbf_gym.configs``."""
