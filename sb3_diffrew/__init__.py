"""sb3-diffrew: multi-agent RL for cooperative driving with the differentiated reward."""

from importlib.metadata import PackageNotFoundError, version

try:  # one source of the version: the installed package's metadata (pyproject.toml)
    __version__ = version("sb3-diffrew")
except PackageNotFoundError:  # a clone used without `pip install`
    __version__ = "unknown"
