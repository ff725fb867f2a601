"""
Command line: make a readable bag of a recording whose recorder was killed.

``recover_bag runs/bag_x`` (or ``runs/bag_x/bag_x_0.mcap``) copies every intact message into
``runs/bag_x_recovered`` with a fresh index and metadata.yaml, prints what it recovered and
every part it lost (bytes, message count, time range, cause).

Exit status: 0 nothing lost; 3 recovered, but something was lost (damaged or cut-off parts);
1 nothing could be recovered, or the output cannot be written; 2 bad command line.
"""

import argparse
import sys

from robust_adaptive_control.recording.bag_reader import message_counts
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.recover import default_output
from robust_adaptive_control.recording.recover import recover

EXIT_LOST = 3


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
    :return: 0 when nothing was lost, 3 when something was, 1 when nothing could be recovered
        or the output cannot be written.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    output = args.output or default_output(args.bag)
    try:
        report = recover(args.bag, output, compression=args.compression)
        counts = message_counts(report.output)
    except (BagError, OSError) as err:
        print(f'recover_bag: error: {err}', file=sys.stderr)
        return 1
    print(f'recovered {sum(counts.values())} messages into {report.output}')
    for topic, count in counts.items():
        print(f'  {topic}: {count}')
    if report.complete:
        return 0
    lost = report.lost_messages
    print(f'LOST: {"an unknown number of" if lost is None else lost} message(s)'
          + ('' if report.expected is None else f' (the file counted {report.expected})')
          + f' in {len(report.lost)} part(s):', file=sys.stderr)
    for part in report.lost:
        print(f'  {part.describe()}', file=sys.stderr)
    return EXIT_LOST


if __name__ == '__main__':
    sys.exit(main())
