"""Gripper-position goals for `strata eval goals` on Fetch skills whose discriminator sees
`gripper_pos`: gymnasium-robotics's FetchPush goal sampling applied to the gripper, i.e. the
start gripper position plus U(-0.15, 0.15) in x and y (its `target_range`), at the start
gripper's height. One goal per line, x y z. The start is what `strata eval goals --json`
reports as "start" (FetchPush's settled start pose; it does not depend on the seed).

usage: python3 scripts/fetch_goals.py X Y Z [N (64)] [SEED (1)] > configs/goals-fetch-push-gripper.txt
"""
import random
import sys

TARGET_RANGE = 0.15


def main():
    x, y, z = (float(v) for v in sys.argv[1:4])
    n = int(sys.argv[4]) if len(sys.argv) > 4 else 64
    rng = random.Random(int(sys.argv[5]) if len(sys.argv) > 5 else 1)
    for _ in range(n):
        dx, dy = (rng.uniform(-TARGET_RANGE, TARGET_RANGE) for _ in range(2))
        print(f"{x + dx:.4f} {y + dy:.4f} {z:.4f}")


if __name__ == "__main__":
    main()
