"""Checks the workspace's layering, the rule written at the top of Cargo.toml: a crate under
shared/ depends (normal, dev or build) on no crate under services/ or tests/, and no crate
depends on the `magtrack` command crate (services/magtrack), which sits on top of them all.
Reads `cargo metadata --format-version 1 --no-deps`.

usage: check_layers.py [ROOT]     (exit 1 naming every arrow that runs the wrong way)
"""

import json
import os
import subprocess
import sys

root = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else ".")
meta = json.loads(subprocess.run(["cargo", "metadata", "--format-version", "1", "--no-deps", "--offline"],
                                 cwd=root, check=True, capture_output=True, text=True).stdout)
workspace = meta["workspace_root"]


def layer(path):
    """The top folder of a crate's directory: shared, services or tests."""
    return os.path.relpath(path, workspace).split(os.sep)[0]


crates = {p["name"]: os.path.dirname(p["manifest_path"]) for p in meta["packages"]}
failures = []
for package in meta["packages"]:
    here = os.path.dirname(package["manifest_path"])
    for dep in package["dependencies"]:
        if dep["name"] not in crates:
            continue  # not a workspace crate
        there = crates[dep["name"]]
        kind = dep["kind"] or "normal"
        arrow = f"{package['name']} ({os.path.relpath(here, workspace)}) → {dep['name']} " \
                f"({os.path.relpath(there, workspace)}), a {kind} dependency"
        if layer(here) == "shared" and layer(there) in ("services", "tests"):
            failures.append(f"{arrow}: a shared crate may use only shared crates")
        if os.path.relpath(there, workspace) == os.path.join("services", "magtrack"):
            failures.append(f"{arrow}: nothing may use the command crate")
for f in failures:
    print("layers: FAILED:", f)
print(f"layers: {len(crates)} crates, {len(failures)} arrows the wrong way")
sys.exit(1 if failures else 0)
