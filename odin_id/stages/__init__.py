"""The stage layer: the functions that read and write a run folder (``RUN/derived``).

Each stage calls the algorithms (``odin_id.video``, ``odin_id.fusion``, ``odin_id.identification``,
``odin_id.planning``, ``odin_id.fmu``) on the run's recordings and writes its outputs as one set. The
CLI is a thin layer over these functions.
"""
