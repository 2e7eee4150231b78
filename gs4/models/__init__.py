"""The networks: the Gaussian Prediction Model (and its non-learned baseline) and the Gaussian Refinement Network."""

from gs4.models.baseline import BaselinePredictor
from gs4.models.predictor import Predictor, PredictorConfig, load_predictor
from gs4.models.refiner import load_refiner

__all__ = ["BaselinePredictor", "Predictor", "PredictorConfig", "load_predictor", "load_refiner"]
