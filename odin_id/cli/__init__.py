"""The `odin` command line: argument parsing and printing only; the work is in the library.

Each command lives in its own module here with ``register(subparsers)``; ``main.py`` lists them.
"""
