"""exotutor control core: leg dynamics, gait reference, patient simulator, controllers.

This package never imports ``backend`` or ``sessions``: it runs and is tested on its own.
"""

__version__ = "0.1.0"
