"""Table 1 of the paper, side by side: NLP (N = 1000, Heun) and STPP_2..4 for several targets, plus the
paper's pool runs with 0.9 s ramps (STPP_1, STPP_2). Prints final times, the paper's values where known,
the STPP excess over the NLP time, wall times and the DOP853 check of each plan.

    python benchmarks/table1.py [--starts 8] [--nodes 1000] [--csv table1.csv]
"""

import argparse

from odin_id.planning.bench import format_table1, table1


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--nodes", type=int, default=1000)
    ap.add_argument("--csv")
    a = ap.parse_args()
    df = table1(starts=a.starts, nodes=a.nodes, progress=True)
    print(format_table1(df))
    if a.csv:
        df.to_csv(a.csv, index=False)


if __name__ == "__main__":
    main()
