"""satphase: attitude prediction and generalized Montgomery phase for self-deforming spacecraft."""

__version__ = '0.1.0'
