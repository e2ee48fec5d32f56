"""The signing passphrase option every fleet command shares (``run``, ``up``, ``gcs``,
``bridge``, ``vessel``, ``sim``): ``--signing-passphrase-file FILE`` (its first line), else the
environment variable ``FLEETPILOT_SIGNING_PASSPHRASE``; the key is SHA-256 of the passphrase,
as MAVProxy's ``signing setup`` / ``signing key`` make it (:mod:`autopilot.mavlink.signing`).
A missing, unreadable or empty file is bad input: one line, exit 2."""

from __future__ import annotations

import argparse
from pathlib import Path

from autopilot.cli import BadInput

OPTION_HELP = ("sign every MAVLink message with the key of the passphrase on this file's first line "
               "(default: $FLEETPILOT_SIGNING_PASSPHRASE; unset: unsigned) and refuse unsigned ones")


def add_signing_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--signing-passphrase-file", type=Path, default=None, metavar="FILE", help=OPTION_HELP)


def signing_passphrase(args: argparse.Namespace) -> str | None:
    """The passphrase the command was given (None: unsigned); BadInput on a bad file."""
    from autopilot.mavlink.signing import PassphraseError, passphrase_from

    try:
        return passphrase_from(getattr(args, "signing_passphrase_file", None))
    except PassphraseError as exc:
        raise BadInput(str(exc)) from None


def signing_key(args: argparse.Namespace) -> bytes | None:
    """The key of :func:`signing_passphrase` (None: unsigned)."""
    from autopilot.mavlink.signing import key_of_passphrase

    passphrase = signing_passphrase(args)
    return None if passphrase is None else key_of_passphrase(passphrase)
