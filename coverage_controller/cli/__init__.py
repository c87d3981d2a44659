"""``covctl``: the project's command line, one small module per verb over the layers below.

:func:`~.main.main` parses the verb and imports only its module, so ``covctl
bag info`` does not pay for matplotlib or rclpy.
"""

from .main import main

__all__ = ["main"]
