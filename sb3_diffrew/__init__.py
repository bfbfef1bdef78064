"""sb3-diffrew: multi-agent RL for cooperative driving with the differentiated reward."""

__version__ = "0.1.0"
