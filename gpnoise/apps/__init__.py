"""The applications, on top of the library (which never imports them): the command line, the demo and its
report, the case study, the paper's experiments, the plots and the notebook runner."""

__all__ = []

__all__: list[str] = []
