"""`pip install .` (not only editable) must carry the templates, the built-in specs and the
shipped URDFs: check the wheel's contents."""
import subprocess
import sys
import zipfile

from codegen import spec


def test_wheel_carries_package_data(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path),
                    "."], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("ahc-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for ex in spec.examples():
        assert f"codegen/specs/{ex}.toml" in names
    assert {"codegen/robots/planar2.urdf", "codegen/robots/planar3.urdf"} <= names
    assert any(n.startswith("ahc_templates/") and n.endswith(".j2") for n in names)
    assert any(n.endswith("entry_points.txt") for n in names)
