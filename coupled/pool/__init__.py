"""The RVE worker pool: one DEM packing per Gauss point, resident in worker processes.

Rooms: ``host`` (the worker side: the RVEs of one shard and the commands they answer),
``backends`` (where workers run: this process, local processes, MPI ranks), ``master``
(:class:`RVEPool`, the constitutive response the FEM sees, with the resident and the
serialized transports).
"""
from .backends import (BACKENDS, Backend, MPIBackend, ProcessBackend, Reply, SerialBackend,
                       WorkerDied, WorkerError, make_backend, mpi_world_size, mpi_worker_loop)
from .host import Assignment, RVEHost, RVEOptions, RVEState, correction, state_file
from .master import TRANSPORTS, RVEPool, Timing

__all__ = ["BACKENDS", "Backend", "MPIBackend", "ProcessBackend", "Reply", "SerialBackend",
           "WorkerDied", "WorkerError", "make_backend", "mpi_world_size", "mpi_worker_loop",
           "Assignment", "RVEHost", "RVEOptions", "RVEState", "correction", "state_file",
           "TRANSPORTS", "RVEPool", "Timing"]
