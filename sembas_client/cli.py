"""Command line for a synthetic-shape exploration (``python -m sembas_client``)."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

from .config import ExplorerConfig
from .driver import run
from .io import save_record
from .shapes import Sphere, make_shape


def configure_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--shape", choices=["sphere", "cube", "spheres"], default="sphere")
    parser.add_argument("--dims", type=int, default=3)
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--jump-distance", type=float, default=0.07)
    parser.add_argument("--boundary-points", type=int, default=250)
    parser.add_argument("--adherer", choices=["binary", "constant"], default="binary")
    parser.add_argument("--sampler", choices=["uniform", "sobol", "halton"], default="uniform")
    parser.add_argument("--out", help="write the exploration record (JSON) here")
    parser.set_defaults(handler=main_from_args)
    return parser


def main_from_args(args: argparse.Namespace) -> int:
    shape = make_shape(args.shape, args.dims)
    # A known interior point, so global search also succeeds in high dimensions.
    config = ExplorerConfig(dims=args.dims, seed=args.seed, jump_distance=args.jump_distance,
                            boundary_points=args.boundary_points, adherer=args.adherer,
                            global_sampler=args.sampler,
                            global_initial_points=((0.5,) * args.dims,) if args.dims > 4
                            else ())
    started = time.perf_counter()
    record = run(shape, config)
    elapsed = time.perf_counter() - started
    print(f"shape          {args.shape} in {args.dims}-D (seed {args.seed})")
    print(f"finished       {record.phase} ({record.done_reason})")
    print(f"boundary       {len(record.boundary)} points")
    print(f"samples        {record.sample_count} " + ", ".join(
        f"{k}={v}" for k, v in record.samples_per_stage.items()))
    exact = shape.volume if isinstance(shape, Sphere) or hasattr(shape, "volume") else None
    line = f"volume         {record.volume:.4f}"
    if exact is not None:
        line += f" (analytic {exact:.4f})"
    print(line)
    if record.boundary:
        dist = [shape.distance_to_surface(h.b) for h in record.boundary]
        print(f"surface error  max {max(dist):.4f}, mean {sum(dist) / len(dist):.4f}")
    print(f"elapsed        {elapsed:.2f} s")
    if args.out:
        print(f"record         {save_record(args.out, record)}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = configure_parser(argparse.ArgumentParser(
        prog="python -m sembas_client", description="Explore a synthetic boundary."))
    return int(main_from_args(parser.parse_args(argv)))
