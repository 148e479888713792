"""evsteer: steering prediction from event cameras (Maqueda et al., CVPR 2018), config-driven."""

__version__ = "0.1.0"
