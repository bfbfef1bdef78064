"""QMIX for the slot vector env, with the SB3 interface (learn, predict, save, load)."""

from .policies import QMixer, RNNAgent
from .qmix import QMIX

__all__ = ["QMIX", "QMixer", "RNNAgent"]
