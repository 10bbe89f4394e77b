"""Data in and out: noise-series CSV files (trajectory loaders follow)."""

from gpnoise.data.noise_csv import NoiseSeries, read_noise_csv, write_noise_csv

__all__ = ["NoiseSeries", "read_noise_csv", "write_noise_csv"]
