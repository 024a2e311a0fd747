"""loopdoctor: installs, tunes, supervises and troubleshoots PID loops.

The system of A. Wallén, "Valve diagnostics and automatic tuning" (Lund),
rebuilt as software.  See ``docs/ARCHITECTURE.md`` for the layers.

Importing the package changes nothing outside it (no environment variable, no
thread pool): the command line limits the BLAS threads while a command runs
(:func:`loopdoctor.cli.main`).
"""

__version__ = "0.1.0"
