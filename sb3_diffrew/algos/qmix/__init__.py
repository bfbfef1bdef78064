"""QMIX for the seat vector env, in the sb3-contrib shape: ``policies.py`` (the networks and
``QMIXPolicy``), ``qmix.py`` (the algorithm on SB3's ``BaseAlgorithm``), ``buffer.py`` (the
episode replay)."""

from .policies import QMixer, QMIXPolicy, RNNAgent
from .qmix import QMIX

__all__ = ["QMIX", "QMIXPolicy", "QMixer", "RNNAgent"]
