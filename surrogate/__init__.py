"""femxdem surrogate: the optional torch warm start — a learned Newton matrix.

An ensemble of small MLPs maps a Gauss point's Newton iterate (trial stress, eq. 9 tangent,
increment from the start-of-step state) to a positive-definite softening of the eq. 9
tangent that approximates the finite-increment secant of the DEM map, trained on secant
pairs of restore trials. Newton uses it as its matrix; the DEM evaluates every iterate and
produces every committed state. Reference: docs/surrogate.md.

    from surrogate import MatrixPredictor, train
    report = train(["rve_log.h5"], "model.pt")        # femxdem train rve_log.h5 --out model.pt
    pred = MatrixPredictor.load("model.pt")
    D_N, trusted = pred.matrix(stress, tangent, grad_du)
"""
from .data import SecantPairs, check_file, load_pairs, split_by_group
from .predictor import MatrixPredictor
from .train import TrainReport, train

__all__ = ["MatrixPredictor", "train", "TrainReport", "load_pairs", "SecantPairs",
           "check_file", "split_by_group"]
