"""python -m beamlock.passwords: the logins of a secured router, one per role.

    python -m beamlock.passwords --out DIR [--force]

writes into DIR (made if needed, mode 0700):

    passwords          the router's dictionary: one `login:password` line per role (zenoh's
                       usrpwd dictionary_file; compose mounts it at /etc/zenoh/beamlock/passwords)
    <login>.password   each login's password alone (a client's --password-file or
                       $BEAMLOCK_PASSWORD_FILE; compose hands each service its own as a secret)

for every role of the generated access control (services/router_acl.py ROLES): the operator,
one login per service process, named as the service, and the observer.  The passwords are
random (24 bytes, URL-safe), the files mode 0600; existing files are not overwritten without
--force.  deploy/secrets.example is such a directory with passwords everybody knows (written by
`python -m services.router_acl --write`): a deployment makes its own and points
$BEAMLOCK_SECRETS at it (docs/SECURITY.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

from services.router_acl import DICTIONARY_FILE, make_passwords
from services.flags import FlagParser


def main(argv: list[str] | None = None) -> int:
    ap = FlagParser(prog="python -m beamlock.passwords",
                                 description="Random passwords for every login of the secured router: its "
                                             "dictionary and one password file per login.")
    ap.add_argument("--out", required=True, type=Path, help="directory to write (made if needed)")
    ap.add_argument("--force", action="store_true", help="replace files already there")
    args = ap.parse_args(argv)
    try:
        made = make_passwords(args.out, force=args.force)
    except (FileExistsError, OSError) as exc:
        print(f"beamlock.passwords: {exc}", file=sys.stderr)
        return 2
    print(f"{args.out}: {DICTIONARY_FILE} (the router's) and {len(made)} password files: {', '.join(made)}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
