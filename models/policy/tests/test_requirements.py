"""Both recipes install into one virtualenv, so a package both pin must carry the same pin."""

from __future__ import annotations

from pathlib import Path

RECIPES = Path(__file__).resolve().parents[2]


def pins(path: Path) -> dict[str, str]:
    """`name==version` lines of a requirements file, names normalised as pip compares them."""
    found: dict[str, str] = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            found[name.strip().lower().replace("_", "-")] = version.strip()
    return found


def test_the_two_recipes_pin_shared_packages_alike() -> None:
    gazelnn = pins(RECIPES / "gazelnn" / "requirements.txt")
    policy = pins(RECIPES / "policy" / "requirements.txt")
    policy.update(pins(RECIPES / "policy" / "requirements-train.txt"))
    shared = sorted(set(gazelnn) & set(policy))
    # torch is why they share one environment: about 6 GB of CUDA wheels.
    assert "torch" in shared
    differing = {
        name: (gazelnn[name], policy[name]) for name in shared if gazelnn[name] != policy[name]
    }
    assert differing == {}, f"pins differ (gazelnn, policy): {differing}"


def test_pins_reads_names_and_versions_and_skips_the_rest(tmp_path: Path) -> None:
    path = tmp_path / "requirements.txt"
    path.write_text("# a comment\nTorch==2.0  # trailing\nsome_pkg==1.2\n./env\nloose>=3\n")
    assert pins(path) == {"torch": "2.0", "some-pkg": "1.2"}
