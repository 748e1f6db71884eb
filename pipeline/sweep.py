"""Parameter sweeps on Dask distributed (``python -m pipeline sweep FILE``): being written."""
from __future__ import annotations


def add_arguments(parser) -> None:
    parser.add_argument("file", help="sweep file, e.g. configs/sweeps/smoke-friction.yaml")
    parser.add_argument("--scheduler", default=None, help="address of a running scheduler, tcp://host:8786")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core)")
    parser.add_argument("--results", default="results", help="results root folder (default results/)")


def main(args) -> int:
    raise NotImplementedError("sweeps are not implemented yet")
