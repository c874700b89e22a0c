"""The `odin` command line: argument parsing and printing only, over the stages (odin_id.stages) and
the algorithms; the work is in the library.

Each command lives in its own module here with ``register(subparsers)`` and ``run(args)``; ``main.py``
discovers them. A command module imports its stage inside ``run``: `odin --help` imports every command
module, and should not pay for the stages' heavy imports.
"""
