"""The two distributions: the vehicle install (pyproject.toml) and the shore tools (tools/pyproject.toml)
share the import root sonar_proposals; every package folder belongs to exactly one of them."""

from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = tomllib.loads((ROOT / "pyproject.toml").read_text())
TOOLS = tomllib.loads((ROOT / "tools" / "pyproject.toml").read_text())


def folders(project: dict, base: Path) -> dict[str, Path]:
    """Each listed package -> its folder, from package-dir as setuptools resolves it (a parent's entry
    covers its sub-packages)."""
    st = project["tool"]["setuptools"]
    dirs = st["package-dir"]
    out = {}
    for pkg in st["packages"]:
        parent = max((p for p in dirs if pkg == p or pkg.startswith(p + ".")), key=len)
        out[pkg] = (base / dirs[parent] / Path(*pkg[len(parent) :].split(".")[1:])).resolve()
    return out


def test_every_package_folder_is_in_exactly_one_distribution():
    vehicle = folders(VEHICLE, ROOT)
    tools = folders(TOOLS, ROOT / "tools")
    assert not set(vehicle) & set(tools)
    listed = {path for path in (*vehicle.values(), *tools.values())}
    for path in listed:
        assert (path / "__init__.py").is_file(), path
    on_disk = set()
    for top in ("protocol", "runtime", "export", "trainer", "batch", "view"):
        on_disk |= {
            p.parent.resolve() for p in (ROOT / top).rglob("__init__.py") if "__pycache__" not in p.parts
        }
    assert on_disk == listed, f"not packaged: {sorted(map(str, on_disk - listed))}"


def test_the_vehicle_install_is_protocol_and_runtime_with_three_commands():
    vehicle = folders(VEHICLE, ROOT)
    assert all(pkg.split(".")[1] in ("protocol", "runtime") for pkg in vehicle)
    assert set(VEHICLE["project"]["scripts"]) == {"sonar-proposald", "sonar-detect", "sonar-replay"}
    deps = {d.split(">")[0].split("=")[0].split(";")[0].strip() for d in VEHICLE["project"]["dependencies"]}
    assert deps == {"numpy", "onnxruntime", "eclipse-zenoh", "tomli"}
    # no checkpoints or figures as package data
    assert not any(
        ".pt" in g for globs in VEHICLE["tool"]["setuptools"]["package-data"].values() for g in globs
    )


def test_every_command_points_at_a_module_of_its_own_distribution():
    for project, base in ((VEHICLE, ROOT), (TOOLS, ROOT / "tools")):
        pkgs = folders(project, base)
        for name, target in project["project"]["scripts"].items():
            module, func = target.split(":")
            pkg, mod = module.rsplit(".", 1)
            assert pkg in pkgs, f"{name}: {pkg} is not in {project['project']['name']}"
            source = (pkgs[pkg] / f"{mod}.py").read_text()
            assert f"def {func}(" in source, f"{name}: {target}"


def test_the_tools_pin_the_vehicle_version():
    version = VEHICLE["project"]["version"]
    assert TOOLS["project"]["version"] == version
    assert f"sonar-proposals=={version}" in TOOLS["project"]["dependencies"]
