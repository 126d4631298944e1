"""Write the procedural test objects (core/procedural.py) as PLY files, for `make poses`.

Usage: python tools/procedural_objects.py OUTDIR [NAME ...]  -> OUTDIR/NAME.ply (all objects by default)
"""

import sys
from pathlib import Path

from turntable_scanner.core.mesh_io import write_mesh
from turntable_scanner.core.procedural import OBJECTS, make


def main(argv) -> None:
    out = Path(argv[0] if argv else "out/objects")
    out.mkdir(parents=True, exist_ok=True)
    for name in argv[1:] or list(OBJECTS):
        print(write_mesh(make(name), out / f"{name}.ply"))


if __name__ == "__main__":
    main(sys.argv[1:])
