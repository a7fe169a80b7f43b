"""``uam-sitl keygen FILE``: write a new MAVLink 2 signing key file (32 random bytes as hex, mode 0600).

Give the file to ``uam-sitl up --mavlink-key FILE`` (or ``[autopilot] signing_key_file``) and to the
ground station (``uam-gcs paper --mavlink-key FILE``); MAVProxy signs with ``signing key $(cat FILE)``
(``uam_sitl.contracts.signing``; docs/CLIENTS.md, "MAVLink signing: who can sign"). An existing file
is kept unless ``--force``.
"""

from __future__ import annotations

import sys


def add_arguments(parser) -> None:
    parser.add_argument("file", metavar="FILE", help="the key file to write")
    parser.add_argument("--force", action="store_true", help="overwrite FILE if it exists")


def run(args) -> int:
    from uam_sitl.contracts.signing import write_key_file  # loads pymavlink: not on every uam-sitl command

    try:
        write_key_file(args.file, force=args.force)
    except FileExistsError:
        print(f"uam-sitl keygen: {args.file} exists; keeping it (--force overwrites it)", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"uam-sitl keygen: cannot write {args.file}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"wrote a MAVLink signing key to {args.file} (mode 0600); "
          f"use it with: uam-sitl up --mavlink-key {args.file}")
    return 0
