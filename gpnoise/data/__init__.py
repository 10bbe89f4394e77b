"""Data in and out: trajectories, error series, noise-series CSV files, public datasets."""

from gpnoise.data.datasets import find_dataset, fr1_xyz_error
from gpnoise.data.noise_csv import NoiseSeries, read_noise_csv, write_noise_csv
from gpnoise.data.trajectory import (
    ALIGNMENTS,
    FORMATS,
    DuplicateTimestampWarning,
    ErrorSeries,
    Trajectory,
    associate,
    position_error,
    read_trajectory,
    umeyama,
)

__all__ = ["ALIGNMENTS", "FORMATS", "DuplicateTimestampWarning", "ErrorSeries", "NoiseSeries",
           "Trajectory", "associate", "find_dataset", "fr1_xyz_error", "position_error", "read_noise_csv",
           "read_trajectory", "umeyama", "write_noise_csv"]  # fmt: skip
