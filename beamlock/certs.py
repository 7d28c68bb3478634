"""python -m beamlock.certs: a test CA and leaf certificates for the router's TLS (and mTLS).

    python -m beamlock.certs --out DIR [--ip 127.0.0.1 ...] [--dns router ...]
                             [--client-name NAME] [--days 825] [--force]

writes into DIR (made if needed):

    ca.pem, ca-key.pem           the CA (keep ca-key.pem to sign more leaves; clients need only ca.pem)
    router.pem, router-key.pem   the router's leaf: CA:FALSE, serverAuth, subjectAltName = every --ip
                                 and --dns (default IP:127.0.0.1 and DNS:localhost)
    client.pem, client-key.pem   a client leaf for mutual TLS: CA:FALSE, clientAuth, CN = --client-name

The keys are EC P-256 in PKCS#8 PEM, written mode 0600.  Zenoh's TLS (rustls)
refuses a server certificate that is itself a CA (`CaUsedAsEndEntity`) or whose
subjectAltName lacks the address or name the client connects to: a client
connecting to tls/router:7447 needs `--dns router`, one connecting to
tls/10.0.0.5:7447 needs `--ip 10.0.0.5`.  Existing files are not overwritten
without --force.

This is a test CA, made with the system's `openssl`: for a real deployment, use
your organisation's CA, or at least keep ca-key.pem off the machines.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from services.flags import FlagParser, integer

FILES = ("ca.pem", "ca-key.pem", "router.pem", "router-key.pem", "client.pem", "client-key.pem")
DEFAULT_IPS = ("127.0.0.1",)
DEFAULT_DNS = ("localhost",)


class CertError(RuntimeError):
    """openssl missing or failing, a bad address, or files that would be overwritten."""


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("openssl not found on PATH (install it, e.g. `apt-get install openssl`)")
    r = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise CertError(f"openssl {args[0]} failed: {last}")


def _new_key(path: Path, cwd: Path) -> None:
    _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path), cwd=cwd)
    os.chmod(path, 0o600)


def _sign_leaf(tmp: Path, out: Path, name: str, cn: str, ext: list[str], days: int) -> None:
    key, csr, cnf = out / f"{name}-key.pem", tmp / f"{name}.csr", tmp / f"{name}.ext"
    _new_key(key, tmp)
    _openssl("req", "-new", "-key", str(key), "-subj", f"/CN={cn}", "-out", str(csr), cwd=tmp)
    cnf.write_text("\n".join(ext) + "\n")
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(out / "ca.pem"), "-CAkey", str(out / "ca-key.pem"),
             "-set_serial", "0x" + os.urandom(16).hex(), "-days", str(days), "-sha256",
             "-extfile", str(cnf), "-out", str(out / f"{name}.pem"), cwd=tmp)


def make_certs(out: Path | str, ips: tuple[str, ...] | list[str] = DEFAULT_IPS,
               dns: tuple[str, ...] | list[str] = DEFAULT_DNS, client_name: str = "client", days: int = 825,
               force: bool = False) -> dict[str, Path]:
    """Write the CA, the router's leaf and a client leaf into `out`; returns {file name: path}."""
    out = Path(out)
    for ip in ips:
        try:
            ipaddress.ip_address(ip)
        except ValueError:
            raise CertError(f"--ip {ip!r} is not an IP address (names go in --dns)") from None
    for name in (*dns, client_name):
        if not name or any(c in name for c in "/,=\n\\\"") or name != name.strip():
            raise CertError(f"{name!r} is not a usable name (no '/', ',', '=', quotes or spaces at the ends)")
    if not ips and not dns:
        raise CertError("the router's certificate needs at least one --ip or --dns")
    if days < 1:
        raise CertError("--days must be at least 1")
    out.mkdir(parents=True, exist_ok=True)
    present = [f for f in FILES if (out / f).exists()]
    if present and not force:
        raise CertError(f"{out} already holds {', '.join(present)}; give --force to replace them")
    san = ",".join([f"IP:{ip}" for ip in ips] + [f"DNS:{d}" for d in dns])
    with tempfile.TemporaryDirectory(prefix="beamlock-certs-") as t:
        tmp = Path(t)
        _new_key(out / "ca-key.pem", tmp)
        _openssl("req", "-x509", "-new", "-key", str(out / "ca-key.pem"), "-subj", "/CN=beamlock test CA",
                 "-days", str(days), "-sha256",
                 "-addext", "basicConstraints=critical,CA:TRUE,pathlen:0",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign",
                 "-out", str(out / "ca.pem"), cwd=tmp)
        _sign_leaf(tmp, out, "router", "beamlock router",
                   ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature",
                    "extendedKeyUsage=serverAuth", f"subjectAltName={san}"], days)
        _sign_leaf(tmp, out, "client", client_name,
                   ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature",
                    "extendedKeyUsage=clientAuth", f"subjectAltName=DNS:{client_name}"], days)
    return {f: out / f for f in FILES}


def build_parser(prog: str = "python -m beamlock.certs") -> argparse.ArgumentParser:
    p = FlagParser(prog=prog, description="Make a test CA and leaf certificates for the router's "
                                                       "TLS and clients' mutual TLS (needs the system's openssl).")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write the PEM files into")
    p.add_argument("--ip", action="append", default=None, metavar="ADDR",
                   help="an address clients connect to, in the router's subjectAltName; repeatable "
                        f"(default {', '.join(DEFAULT_IPS)} when neither --ip nor --dns is given)")
    p.add_argument("--dns", action="append", default=None, metavar="NAME",
                   help="a host name clients connect to (e.g. `router` in compose); repeatable "
                        f"(default {', '.join(DEFAULT_DNS)} when neither --ip nor --dns is given)")
    p.add_argument("--client-name", default="client", help="common name of the client certificate (default client)")
    p.add_argument("--days", type=integer(1, 36_500), default=825, help="validity in days (default 825)")
    p.add_argument("--force", action="store_true", help="replace existing files in DIR")
    return p


def main(argv: list[str] | None = None, prog: str = "python -m beamlock.certs") -> int:
    """Parse argv (without the program name), write the files, print what was written; 0, or 2 with a
    one-line reason on stderr."""
    args = build_parser(prog).parse_args(argv)
    if args.ip is None and args.dns is None:
        ips, dns = DEFAULT_IPS, DEFAULT_DNS
    else:
        ips, dns = tuple(args.ip or ()), tuple(args.dns or ())
    try:
        files = make_certs(args.out, ips, dns, args.client_name, args.days, args.force)
    except (CertError, OSError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    names = ", ".join([f"IP:{i}" for i in ips] + [f"DNS:{d}" for d in dns])
    print(f"wrote {', '.join(files)} to {args.out} (router certificate for {names}; "
          f"client certificate CN={args.client_name})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
