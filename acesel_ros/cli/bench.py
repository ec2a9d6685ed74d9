"""PLACEHOLDER (packaging scaffold): `acesel-bench` is not implemented yet; the real module replaces this."""
import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(prog="acesel-bench", description="Benchmark the localizer. (not implemented yet)")


def main(argv=None) -> int:
    build_parser().parse_args(argv)
    print("acesel-bench: not implemented yet", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
