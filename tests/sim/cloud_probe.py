"""``progvlm cloud`` with the launcher's options, then a note of every ``progvlm.sim`` module it loaded
(``cloud_modules.json`` beside its ``--report``). Run as a script, so it imports nothing else (test helper)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from progvlm.cloud.node import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    try:
        code = main(argv)
    finally:
        report = Path(argv[argv.index("--report") + 1])
        report.with_name("cloud_modules.json").write_text(
            json.dumps(sorted(m for m in sys.modules if m == "progvlm.sim" or m.startswith("progvlm.sim."))))
    raise SystemExit(code)
