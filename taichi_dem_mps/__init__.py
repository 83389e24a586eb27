"""taichi-dem-mps: a 2-D DEM-MPS multiscale-link simulator (Gotoh et al.) written in Taichi."""

__version__ = "0.1.0"
