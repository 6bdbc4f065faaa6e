"""Tuning of filter sensor models by differentiating navigation losses through the batched EKF (experimental).

The interface may change. `LearnableModel` holds a filter `ImuModel` with bounded, learnable parameters
(`project` maps a fitted model onto another structure); `TuningProblem` + `run_losses` run the batched
error-state EKF over Monte-Carlo replicates of a flight and back-propagate navigation losses (`Loss`: nll, mse,
innovation) into them; `train` fits them with train / validation replicates, early stopping and memory
controls; `tune_command` does it all from a YAML file (`torchins tune CONFIG`).
"""
from .engine import RunOutput, TuningProblem, run_losses
from .losses import Loss, LossObserver, as_losses, objective_value
from .params import LearnableModel, model_yaml, project
from .train import TrainResult, apply_gradients, plot_learning_curve, train

__all__ = ["LearnableModel", "Loss", "LossObserver", "RunOutput", "TrainResult", "TuningProblem", "apply_gradients",
           "as_losses", "model_yaml", "objective_value", "plot_learning_curve", "project", "run_losses", "train",
           "tune_command"]


def __getattr__(name):
    if name == "tune_command":  # the command pulls in the scenario machinery: load it on use only
        from .command import tune_command
        return tune_command
    raise AttributeError(f"module 'torchins.tuning' has no attribute {name!r}")
