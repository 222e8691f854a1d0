"""The embedding engines' shared pieces live below both engines (no import circle)."""

from __future__ import annotations

import subprocess
import sys


def test_ray_engine_does_not_import_the_local_engine():
    code = "import sys, sieve.encoders.ray_engine; sys.exit('sieve.encoders.embed' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_shared_names_stay_importable_from_embed():
    from sieve.encoders import embed, engine

    for name in ("ClipEncoder", "ProgressFactory", "bad_episode_error", "check_output"):
        assert getattr(embed, name) is getattr(engine, name)
    assert embed._Sink is engine.Sink
