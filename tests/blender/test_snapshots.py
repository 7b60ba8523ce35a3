"""Snapshots where there is no oracle: the node groups' topology, the LH
proposal on the nested-spheres phantom, and the keys of the `stats` record. A change shows a
reviewer exactly what moved; PETCT_UPDATE_SNAPSHOTS=1 rewrites them (then review the diff)."""
import json
import os

import pytest

SNAPSHOTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "snapshots")


def check(name: str, text: str):
    path = os.path.join(SNAPSHOTS, name)
    if os.environ.get("PETCT_UPDATE_SNAPSHOTS") or not os.path.exists(path):
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
        if not os.environ.get("PETCT_UPDATE_SNAPSHOTS") and os.environ.get("CI"):
            pytest.fail(f"snapshot {name} was missing (written now: commit it)")
        return
    with open(path, encoding="utf-8") as f:
        expected = f.read()
    assert text == expected, f"snapshot {name} changed: rerun with PETCT_UPDATE_SNAPSHOTS=1 and review the diff"


def topology(ng) -> str:
    """A node group as text: interface, nodes (type, operation) and links, in a stable order."""
    lines = [f"group {ng.name}"]
    for item in ng.interface.items_tree:
        if item.item_type == "SOCKET":
            lines.append(f"  {item.in_out.lower()} {item.name} {item.socket_type}")
    names = {n: f"{n.bl_idname}{':' + n.operation if hasattr(n, 'operation') else ''}" for n in ng.nodes}
    for label in sorted(names.values()):
        lines.append(f"  node {label}")
    def socket(sock):   # a group's own sockets by name (their identifiers count up on every rebuild)
        return sock.name if sock.node.bl_idname in ("NodeGroupInput", "NodeGroupOutput") else sock.identifier
    links = sorted(f"  link {names[lk.from_node]}.{socket(lk.from_socket)} -> "
                   f"{names[lk.to_node]}.{socket(lk.to_socket)}" for lk in ng.links)
    return "\n".join(lines + links) + "\n"


def test_node_group_topology(blender):
    from petct_fusion.nodes import groups
    text = "".join(topology(groups.ensure_group(kind)) for kind in sorted(groups.GROUPS))
    check("node_groups.txt", text)


def test_lh_proposal_on_the_phantom():
    from petct_fusion.addon.core import lh, lh_histogram, phantom
    grid, _, _ = phantom.nested_spheres(n=32, noise=2.0, seed=1)
    regions = lh_histogram.propose(lh.classify(grid, lh.LHSettings(method="region")))
    text = "".join(f"{r.kind} FL {r.fl_lo:.0f}..{r.fl_hi:.0f} FH {r.fh_lo:.0f}..{r.fh_hi:.0f} "
                   f"opacity {r.opacity:.2f}\n" for r in regions)
    check("lh_proposal_nested_spheres.txt", text)


def test_stats_record_keys():
    import numpy as np
    from petct_fusion.addon.core import segments, voi
    from petct_fusion.addon.core.grid import Grid, scaled_affine
    pet = Grid(np.ones((12, 12, 12), np.float32) * 3, scaled_affine((2.0, 2.0, 2.0)), "pet", "SUVbw", 0.0, 0.05)
    ct = Grid(np.zeros((12, 12, 12), np.float32), scaled_affine((2.0, 2.0, 2.0)), "ct", "HU", -1000.0, -975.0)
    seg = segments.box_segment(pet, (4, 4, 4), (14, 14, 14), "box")
    check("stats_record_keys.json", json.dumps(sorted(voi.measure(seg, pet, ct)), indent=1) + "\n")
