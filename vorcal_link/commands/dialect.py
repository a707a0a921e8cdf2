"""``vorcal dialect``: where our MAVLink dialect is, and installing it for pymavlink's tools."""

from __future__ import annotations

import argparse

from .. import report

HELP = "the vorcal MAVLink dialect: show where it is, or install it for mavlogdump, mavloss and MAVProxy"

USAGE = ("stock tools then take --dialect vorcal: mavlogdump.py --dialect vorcal LOG, "
         "mavloss.py --dialect vorcal LOG, mavproxy.py --dialect=vorcal ...")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=("path", "install", "uninstall"),
                   help="path: the XML, the module and the install state; install: write the module into "
                        "the pymavlink this Python imports; uninstall: remove what install wrote")
    p.add_argument("--force", action="store_true", help="install over a file called vorcal that is not ours")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")


def run(args: argparse.Namespace) -> int:
    from .. import dialect
    from ..dialect import install as inst

    if args.action == "install":
        rows = [(str(p), what) for p, what in inst.install(force=args.force)]
    elif args.action == "uninstall":
        rows = [(str(p), what) for p, what in inst.uninstall()]
    else:
        rows = [(str(t.path), t.state) for t in inst.targets()]
    doc = {"dialect": dialect.DIALECT_NAME, "xml": str(dialect.XML_PATH), "module": str(inst.MODULE_PATH),
           "pymavlink_dialects": str(inst.pymavlink_dialects()), "action": args.action,
           "files": [{"path": p, "state": s} for p, s in rows]}
    if args.json:
        print(report.dumps(doc, indent=1))
        return 0
    if args.action == "path":
        print(f"xml     {doc['xml']}\nmodule  {doc['module']}")
        print("installed for pymavlink's tools:" if all(s == "current" for _, s in rows)
              else "not installed (or out of date) for pymavlink's tools: run 'vorcal dialect install'")
    for p, s in rows:
        print(f"  {s:<11} {p}")
    if args.action == "install":
        print(USAGE)
    return 0
