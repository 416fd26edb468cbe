"""femxdem surrogate: the optional torch warm-start predictor of the RVE response.

An ensemble of small MLPs maps an RVE's committed state (stress, eq. 9 tangent) and a
displacement-gradient increment to the stress and tangent after it, with a guard that says
when not to trust it. The DEM verifies every committed step; the predictor only warm-starts
Newton. Reference: docs/surrogate.md.

    from surrogate import Predictor, train
    report = train(["dataset.h5"], "model.pt")             # femxdem train dataset.h5 --out model.pt
    pred = Predictor.load("model.pt")
    stress, tangent, trusted = pred.predict(stress_before, tangent_before, grad_du)
"""
from .data import TrainingData, check_file, load_training_data, split_by_group
from .metrics import assess, errors, evaluate
from .predictor import Prediction, Predictor
from .train import TrainReport, train

__all__ = ["Predictor", "Prediction", "train", "TrainReport", "load_training_data",
           "check_file", "split_by_group", "TrainingData", "errors", "assess", "evaluate"]
