"""Skeleton pooling hierarchy and neighbour lists of the official MoDi code.

Re-implements `motion_class.StaticData.calculate_all_pooling_levels` (spec §1.4) with the global-position and
foot-contact entities, and `utils/traits.neighbors_by_distance` (spec §1.5), written from the spec.

Entities of a level, in order: the skeletal entities (entity i = the edge whose child joint is i, entity 0 = root
rotation), then one global-position entity, then one foot-contact entity per foot entity of the level.

`build_hierarchy(parents, feet)` returns the levels coarse -> fine (level 0 = coarsest). Each `Level` carries the
same fields as the JSON `levels` entries of docs/MODEL_FORMAT.md. `pool` of level l maps every entity of level l-1
(index = coarse entity) to its list of entities at level l; level 0 has `pool = None`.

Run `python3 -m modi_py.hierarchy` to print the Jasper and Bandai hierarchies, `--write DIR` to write the goldens
`hierarchy_jasper.json` / `hierarchy_bandai.json`.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, asdict
from typing import Optional

from .atomic import write_json

__all__ = [
    "Level", "build_hierarchy", "levels_to_json", "levels_from_json", "skeletal_levels", "unpool_matrix",
    "JASPER_NAMES", "JASPER_PARENTS", "JASPER_FEET", "JASPER_OFFSETS_CM",
    "BANDAI_NAMES", "BANDAI_PARENTS", "BANDAI_FEET", "hierarchy_golden", "write_hierarchy_goldens",
]

# ---------------------------------------------------------------------------------------------------------------
# Skeleton constants
# ---------------------------------------------------------------------------------------------------------------

#: The Jasper (Mixamo) skeleton of the published model, spec §1.3 (20 joints, entity i = edge into joint i).
JASPER_NAMES = [
    "Hips", "Spine", "Spine1", "Spine2", "Neck", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot",
]
JASPER_PARENTS = [-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 0, 14, 15, 0, 17, 18]
#: Foot entities (LeftFoot, RightFoot).
JASPER_FEET = [16, 19]
#: Offsets in cm of joint i relative to its parent (spec §1.3, from a generated BVH; root offset 0).
#: The right arm is the mirrored left arm (x negated).
JASPER_OFFSETS_CM = [
    [0.0, 0.0, 0.0],
    [0.0051, 8.712, -0.691], [-0.0092, 8.660, -1.275], [0.0063, 9.853, -1.857],
    [0.0163, 11.421, -0.263], [-0.0192, 9.262, 2.363],
    [5.617, 6.732, -0.346], [10.665, -0.183, -2.441], [27.459, 0.0, 0.0], [21.307, 0.0, 0.0],
    [-5.617, 6.732, -0.346], [-10.665, -0.183, -2.441], [-27.459, 0.0, 0.0], [-21.307, 0.0, 0.0],
    [6.858, -6.740, 0.312], [-0.368, -34.732, -4.572], [0.368, -34.657, -6.067],
    [-6.876, -6.733, 0.301], [0.347, -34.795, -4.516], [-0.347, -34.589, -6.070],
]

#: The Bandai Namco Research Motion Dataset skeleton with `joint_Root` and the toes dropped (19 joints).
BANDAI_NAMES = [
    "Hips", "Spine", "Chest", "Neck", "Head",
    "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
    "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
    "UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Foot_R",
]
BANDAI_PARENTS = [-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 0, 16, 17]
#: Foot entities (Foot_L, Foot_R).
BANDAI_FEET = [15, 18]


@dataclass
class Level:
    """One level of the hierarchy; field names match the JSON `levels` entries of MODEL_FORMAT.md.

    entities: J, the total entity count (skeletal + 1 global position + contacts).
    skeletal_parents: parent of each skeletal entity (-1 for the root rotation entity 0).
    global_position_entity: index of the global-position entity (== len(skeletal_parents)).
    contact_entities: one contact entity per foot entity, after the global-position entity.
    foot_entities: the skeletal entity carrying each contact, same order (ascending).
    neighbours: distance-1 neighbour list per entity, self first (spec §1.5 order).
    pool: for level > 0, for each entity of the coarser level l-1, its entities at this level; None for level 0.
    """

    entities: int
    skeletal_parents: list
    global_position_entity: int
    contact_entities: list
    foot_entities: list
    neighbours: list
    pool: Optional[list]

    def to_dict(self) -> dict:
        """The level as a JSON-ready dict (the MODEL_FORMAT.md fields without channels/frames)."""
        return asdict(self)


# ---------------------------------------------------------------------------------------------------------------
# Skeletal pooling (spec §1.4, steps 1-6)
# ---------------------------------------------------------------------------------------------------------------

def _check_parents(parents: list) -> list:
    parents = [int(p) for p in parents]
    if not parents:
        raise ValueError("skeleton has no joints (parents list is empty)")
    if parents[0] != -1:
        raise ValueError(f"parents[0] must be -1 (joint 0 is the root), found {parents[0]}")
    for i, p in enumerate(parents[1:], start=1):
        if not (0 <= p < i):
            raise ValueError(
                f"parents[{i}] = {p}: every non-root joint needs a parent index in [0, {i - 1}] "
                f"(joints ordered parents before children)")
    return parents


def _degree(parents: list) -> list:
    deg = [0] * len(parents)
    for p in parents[1:]:
        deg[p] += 1
    return deg


def _sequences(index: int, deg: list, children: list) -> list:
    """Maximal chains starting at `index` (DFS, children in index order); official `_find_seq`."""
    if deg[index] == 0:
        return [[index]]
    out = [[index]] if (deg[index] > 1 and index != 0) else []
    for c in children[index]:
        sub = _sequences(c, deg, children)
        sub[0] = [index] + sub[0]
        out += sub
    return out


def _pool_one_level(parents: list) -> tuple:
    """One pooling step. Returns (coarse_parents, pool) with pool[c] = fine skeletal entities of coarse entity c."""
    n = len(parents)
    deg = _degree(parents)
    children = [[] for _ in range(n)]
    for j in range(1, n):
        children[parents[j]].append(j)
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 4 * n + 100))
    seqs = _sequences(0, deg, children)
    edge_seqs = [list(zip(s[:-1], s[1:])) for s in seqs]
    groups = {}  # coarse edge (first joint, last joint) -> list of fine edges
    if any(d == 1 for d in deg):
        for edges in edge_seqs:
            parts = [edges[i:i + 2] for i in range(0, len(edges), 2)]
            if len(parts) > 1 and len(parts[-1]) == 1:
                parts[-2] = parts[-2] + parts[-1]
                parts = parts[:-1]
            for part in parts:
                groups[(part[0][0], part[-1][-1])] = part
    else:
        for joint in [j for j in range(n) if deg[j] > 0]:
            firsts = [edges[0] for edges in edge_seqs if edges and edges[0][0] == joint]
            groups[firsts[0]] = firsts
    groups[(-1, 0)] = [(-1, 0)]
    # renumber child joints in ascending order; root stays 0
    new_id = {-1: -1, 0: 0}
    coarse_parents, pool = [], []
    for edge in sorted(groups, key=lambda e: e[1]):
        if edge[1] != 0:
            new_id[edge[1]] = len(coarse_parents)  # child joints are distinct: ids 1, 2, ... in ascending order
        coarse_parents.append(new_id[edge[0]])
        pool.append([e[1] for e in groups[edge]])
    return coarse_parents, pool


def skeletal_levels(parents: list) -> tuple:
    """Skeletal parents and skeletal pool maps, coarse -> fine.

    Returns (all_parents, all_pools): all_parents[l] are the skeletal parents of level l; all_pools[l] (l >= 1) maps
    each skeletal entity of level l-1 to its skeletal entities at level l; all_pools[0] is None. Pooling repeats
    while a level has more than 2 skeletal entities (official loop condition).
    """
    parents = _check_parents(parents)
    all_parents = [parents]
    all_pools = []
    while len(all_parents[-1]) > 2:
        coarse, pool = _pool_one_level(all_parents[-1])
        if len(coarse) >= len(all_parents[-1]):
            raise ValueError(f"pooling does not shrink the skeleton ({len(coarse)} entities); parents {parents}")
        all_parents.append(coarse)
        all_pools.append(pool)
    all_parents = all_parents[::-1]
    all_pools = [None] + all_pools[::-1]
    return all_parents, all_pools


def _neighbours(parents: list, glob: int, feet: list) -> list:
    """Distance-1 neighbour lists (official `neighbors_by_distance`, dist=1), self first."""
    n = len(parents)
    children = [[] for _ in range(n)]
    for j in range(1, n):
        children[parents[j]].append(j)
    nb = [[j] + ([parents[j]] if parents[j] != -1 else []) + children[j] for j in range(n)]
    root = 0
    nb.append([glob] + nb[root])
    for r in list(nb[root]):
        nb[r].append(glob)
    for k, foot in enumerate(feet):
        contact = glob + 1 + k
        nb.append([contact, foot])
        nb[foot].append(contact)
    return nb


def build_hierarchy(parents: list, feet: list) -> list:
    """The full hierarchy, coarse -> fine, as a list of `Level`.

    parents: skeletal parents of the finest level (parents[0] == -1, parents[i] < i).
    feet: skeletal entity indices of the feet at the finest level. They are used in ascending order, like the
        official code (which enumerates the joint names); contact k belongs to the k-th smallest foot.
    """
    parents = _check_parents(parents)
    feet = sorted(int(f) for f in feet)
    if len(set(feet)) != len(feet):
        raise ValueError(f"foot entities must be distinct, found {feet}")
    for f in feet:
        if not (0 <= f < len(parents)):
            raise ValueError(f"foot entity {f} is not a joint index in [0, {len(parents) - 1}]")
    all_parents, all_pools = skeletal_levels(parents)
    n_levels = len(all_parents)
    # feet per level, fine -> coarse through the skeletal pool maps
    feet_levels = [None] * n_levels
    feet_levels[-1] = feet
    for l in range(n_levels - 1, 0, -1):
        fine_feet = feet_levels[l]
        feet_levels[l - 1] = [c for c, group in enumerate(all_pools[l]) if any(f in group for f in fine_feet)]
    levels = []
    for l in range(n_levels):
        sp = all_parents[l]
        glob = len(sp)
        contacts = [glob + 1 + k for k in range(len(feet_levels[l]))]
        n_ent = glob + 1 + len(contacts)
        pool = None
        if l > 0:
            pool = [list(g) for g in all_pools[l]]
            fine_glob = len(all_parents[l])
            pool.append([fine_glob])  # global position pools 1:1
            # coarse contact k -> fine contact k (extra fine contacts stay uncovered)
            for k in range(len(feet_levels[l - 1])):
                pool.append([fine_glob + 1 + k])
        levels.append(Level(
            entities=n_ent,
            skeletal_parents=list(sp),
            global_position_entity=glob,
            contact_entities=contacts,
            foot_entities=list(feet_levels[l]),
            neighbours=_neighbours(sp, glob, feet_levels[l]),
            pool=pool,
        ))
    return levels


def unpool_matrix(level: Level, coarse_entities: int) -> list:
    """Skip unpool matrix M (J_fine, J_coarse) of the official `SkeletonUnpool`: rows L1-normalised 0/1.

    M[f][c] = 1/|{c : f in pool[c]}| if f in pool[c] else 0; a fine entity without a coarse parent gets a zero row.
    """
    if level.pool is None:
        raise ValueError("level 0 has no pool map")
    m = [[0.0] * coarse_entities for _ in range(level.entities)]
    for c, group in enumerate(level.pool):
        for f in group:
            m[f][c] = 1.0
    for row in m:
        s = sum(row)
        if s > 0:
            for c in range(coarse_entities):
                row[c] /= s
    return m


def levels_to_json(levels: list, channels: Optional[list] = None, frames: Optional[list] = None) -> list:
    """The `levels` metadata list of MODEL_FORMAT.md.

    channels, frames: per level (coarse -> fine), e.g. [256,128,64,64,32] and [4,8,16,32,64]; when None the keys
    are left out (as in the hierarchy goldens).
    """
    if channels is not None and len(channels) != len(levels):
        raise ValueError(f"channels has {len(channels)} entries, the hierarchy has {len(levels)} levels")
    if frames is not None and len(frames) != len(levels):
        raise ValueError(f"frames has {len(frames)} entries, the hierarchy has {len(levels)} levels")
    out = []
    for i, lv in enumerate(levels):
        d = {}
        if channels is not None:
            d["channels"] = int(channels[i])
        if frames is not None:
            d["frames"] = int(frames[i])
        d.update(lv.to_dict())
        out.append(d)
    return out


def levels_from_json(items: list) -> list:
    """Inverse of `levels_to_json` (ignores channels/frames)."""
    return [Level(entities=d["entities"], skeletal_parents=d["skeletal_parents"],
                  global_position_entity=d["global_position_entity"], contact_entities=d["contact_entities"],
                  foot_entities=d["foot_entities"], neighbours=d["neighbours"], pool=d["pool"]) for d in items]


def hierarchy_golden(names: list, parents: list, feet: list) -> dict:
    """The golden JSON object: the input skeleton and its levels (coarse -> fine, no channels/frames)."""
    return {"joint_names": list(names), "parents": list(parents), "feet": sorted(feet),
            "levels": levels_to_json(build_hierarchy(parents, feet))}


def write_hierarchy_goldens(out_dir: str) -> list:
    """Write hierarchy_jasper.json and hierarchy_bandai.json into out_dir; returns the paths."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for tag, names, parents, feet in (("jasper", JASPER_NAMES, JASPER_PARENTS, JASPER_FEET),
                                      ("bandai", BANDAI_NAMES, BANDAI_PARENTS, BANDAI_FEET)):
        p = os.path.join(out_dir, f"hierarchy_{tag}.json")
        write_json(p, hierarchy_golden(names, parents, feet), indent=1)
        paths.append(p)
    return paths


def _print(tag: str, parents: list, feet: list) -> None:
    print(f"== {tag}")
    for i, lv in enumerate(build_hierarchy(parents, feet)):
        print(f" level {i}: J={lv.entities} parents={lv.skeletal_parents} feet={lv.foot_entities} "
              f"contacts={lv.contact_entities}")
        print(f"   pool={lv.pool}")
        print(f"   neighbours={lv.neighbours}")


if __name__ == "__main__":
    _print("jasper", JASPER_PARENTS, JASPER_FEET)
    _print("bandai", BANDAI_PARENTS, BANDAI_FEET)
    if len(sys.argv) == 3 and sys.argv[1] == "--write":
        for p in write_hierarchy_goldens(sys.argv[2]):
            print("wrote", p)
