"""stream-cari: live 3D facial caricatures after Shu et al. (2010)."""

__version__ = "0.1.0"
