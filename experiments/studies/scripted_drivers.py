"""How well the scripted CarRacing drivers drive: the average human who makes the demonstrations (how good they
are) or the expert (how much the modified reward leaves to gain), one 1000-frame episode per track; the modified
return at --penalty-k and, from the same episodes, at the authors' effective k = 0.2.

    python experiments/studies/scripted_drivers.py --tracks 10001 10002 10003
    python experiments/studies/scripted_drivers.py --driver expert --tracks 10001 10002 10003
"""

from __future__ import annotations

import argparse

import numpy as np

from rtrrl.config import Params
from rtrrl.envs.carracing import RENDERERS, make_carracing, rescored_return
from rtrrl.envs.drivers import DRIVERS, drive

#: The authors' effective penalty scale (their code counts k = 0.1 twice), at which the table also reads the episodes.
AUTHORS_K = 0.2


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--driver", choices=sorted(DRIVERS), default="average-human")
    parser.add_argument("--tracks", type=int, nargs="+", default=[0, 1, 2, 3, 4, 10001, 10002, 10003])
    parser.add_argument("--seed", type=int, default=0, help="the average human's seed (its noise)")
    env = Params().env
    parser.add_argument("--penalty-k", type=float, default=env.penalty_k, help="centreline penalty k (env.penalty_k)")
    parser.add_argument("--renderer", choices=RENDERERS, default=env.renderer, help="env.renderer")
    args = parser.parse_args(argv)
    env = make_carracing(args.penalty_k, renderer=args.renderer)
    make = DRIVERS[args.driver]
    rows = [drive(env, make(args.seed), track) for track in args.tracks]
    env.close()
    authors = [rescored_return(r["return_standard"], r["return"], args.penalty_k, AUTHORS_K) if args.penalty_k > 0
               else float("nan") for r in rows]
    print(f"| track | modified | modified at k = {AUTHORS_K} | standard | frames | lap finished | speed |\n"
          "|---|---|---|---|---|---|---|")
    for r, a in zip(rows, authors, strict=True):
        print(f"| {r['track']} | {r['return']:.0f} | {a:.0f} | {r['return_standard']:.0f} | {r['frames']} | "
              f"{'yes' if r['lap_finished'] else 'no'} | {r['speed']:.1f} |")
    median = np.median([r["return"] for r in rows])
    print(f"median modified {median:.0f} (at k = {AUTHORS_K}: {np.median(authors):.0f}), standard "
          f"{np.median([r['return_standard'] for r in rows]):.0f}; {sum(r['lap_finished'] for r in rows)} of "
          f"{len(rows)} laps finished")


if __name__ == "__main__":
    main()
