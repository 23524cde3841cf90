"""Launcher for a checkout: ``python cli.py clean ...`` runs the installed console script's
code (:mod:`pipeline.cli`). An installed rotclean has no top-level ``cli`` module."""
from pipeline.cli import main

if __name__ == "__main__":
    main()
