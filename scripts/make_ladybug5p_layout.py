"""Regenerate panok_cv/layouts/ladybug5p.json from the shipped real factory file (heads.from_ladybug_conf)."""
import json
from pathlib import Path

from panok_cv.heads import factory_file, from_ladybug_conf
from panok_cv.io import atomic_write_text

layout = from_ladybug_conf(factory_file("ladybug5p"))
d = layout.to_dict()
d["name"] = "ladybug5p"
d["source"] = ("from_ladybug_conf of the factory ladybug.conf of Ladybug5+ serial 18408834 (BEAMRobotics/libbeam, MIT; "
               "panok_cv/layouts/factory): poses, and equidistant lenses fitted to the real lenses about each axis' raw image")
out = Path(__file__).resolve().parents[1] / "panok_cv" / "layouts" / "ladybug5p.json"
atomic_write_text(out, json.dumps(d, indent=1) + "\n")
print(f"wrote {out}")
