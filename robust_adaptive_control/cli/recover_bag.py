"""
Command line: make a readable bag of a recording whose recorder was killed.

``recover_bag runs/bag_x`` (or ``runs/bag_x/bag_x_0.mcap``) copies every complete record into
``runs/bag_x_recovered`` with a fresh index and metadata.yaml, and prints what it recovered.
"""

import argparse
import sys

from robust_adaptive_control.recording.bag_reader import message_counts
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.recover import default_output
from robust_adaptive_control.recording.recover import recover_bag


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``recover_bag``."""
    parser = argparse.ArgumentParser(
        prog='recover_bag',
        description='Copy the complete records of a truncated MCAP bag (recorder killed, disk '
                    'full) into a new, readable rosbag2 bag.')
    parser.add_argument('bag', help='the damaged bag folder or its .mcap file')
    parser.add_argument('-o', '--output', default=None,
                        help='new bag folder, must not exist (default: <bag>_recovered)')
    parser.add_argument('--compression', choices=('none', 'zstd', 'lz4'), default='none',
                        help='chunk compression of the new bag (default: none)')
    return parser


def main(argv: list[str] | None = None) -> int:
    """
    Run ``recover_bag``.

    :param argv: arguments without the program name; default sys.argv[1:].
    :return: 0 on success, 1 if nothing could be recovered or the output cannot be written.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    output = args.output or default_output(args.bag)
    try:
        target = recover_bag(args.bag, output, compression=args.compression)
        counts = message_counts(target)
    except (BagError, OSError) as err:
        print(f'recover_bag: error: {err}', file=sys.stderr)
        return 1
    print(f'recovered {sum(counts.values())} messages into {target}')
    for topic, count in counts.items():
        print(f'  {topic}: {count}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
