"""The networks: the Gaussian Prediction Model (and its non-learned baseline)."""

from gs4.models.baseline import BaselinePredictor
from gs4.models.predictor import Predictor, PredictorConfig, load_predictor

__all__ = ["BaselinePredictor", "Predictor", "PredictorConfig", "load_predictor"]
