#!/usr/bin/env python3
"""Import an OFFICIAL MoDi generator checkpoint into our `modi-model` safetensors format (docs/MODEL_FORMAT.md).

Self-contained: needs only the standard library, NumPy and PyTorch (the Rust CLI embeds this file and runs it from a
temporary directory). It does not need the official MoDi source on the path: classes that cannot be imported while
unpickling (e.g. `Motion.Quaternions`) are replaced by a stub that keeps their state (`.qs`). Unpickling resolves
only an allow-list of globals (`RestrictedUnpickler`): a crafted file that names any other callable is refused.

    python3 import_official.py --ckpt CKPT.pt --data edge_rot_data.npy --out MODEL.safetensors [--fps 30]
                               [--name NAME] [--feet LeftFoot,RightFoot] [--key g_ema] [--encoder E.pt]
                               [--discriminator]

What it does:
1. `torch.load(ckpt, map_location='cpu', weights_only=False)` (zip or legacy serialisation), reads `args` and checks
   the configuration is the supported one: skeleton, entity Edge, glob_pos, foot, use_velocity, normalize, conv3 or
   conv3fast, not joints_pool, n_inplace_conv 2, quaternion rotations, axis_up 1 (Y up).
2. Reads the topology from `edge_rot_data.npy[0]` (names_with_root without `mixamorig:` prefixes, parents_with_root,
   offset_root + offsets_no_root in cm; feet LeftFoot/RightFoot by default) and rebuilds the pooling hierarchy
   (spec §1.4-1.5, a copy of `modi_py/hierarchy.py`).
3. Checks every `g_ema` key name and shape against that hierarchy and the checkpoint's channels, and the masks,
   unpool matrices and FIR kernels against the hierarchy.
4. Converts: effective weights `weight·mask·scale` gathered on the layer edges as (E, U, O, C), EqualLinear weights
   × 0.01/√512 and biases × 0.01, modulation weights × 1/√512; mean/std (1, J, 4, 1) -> entity-major (J, 4).
5. With `--encoder E.pt` (an official `train_encoder.py` checkpoint {'e', 'e_optim', 'args'}): reads the encoder's
   structure from its weight names and shapes (keep convs per block, channels, predictor width, stop level; the
   file's args say n_inplace_conv = 2, inherited from the generator, but the encoder is built with 1), checks every
   key and shape, mask, scale and blur kernel against the hierarchy and its latent size and W+ rows against the
   generator, converts it to the `encoder.*` tensors of MODEL_FORMAT.md §6 (effective weights gathered on the
   edges, EqualLinear weights × 1/√in) and writes generator + encoder into one file (metadata version 2). Without
   it the output is a generator-only file (version 1), as before.
6. With `--discriminator`: converts the same checkpoint's `d` (the official Discriminator, n_inplace_conv 2) to the
   `discriminator.*` tensors of MODEL_FORMAT.md §7: structure read from its weight names and shapes (keep convs per
   block, channels), every key and shape, mask, scale and blur kernel checked against the hierarchy and the
   generator's frames, effective conv weights gathered on the edges, final_linear weights × 1/√in, minibatch-stddev
   group 4 (the official default). The file is version 3 (with or without an encoder). A checkpoint without `d`
   is refused. The version written is always the lowest that holds the file (`content_version`).
7. Writes the safetensors file by hand (8-byte LE header length, JSON header with F32 dtype/shape/data_offsets and
   `__metadata__` {"modi": JSON}, raw little-endian bytes), atomically (temp file in the same folder + rename).

Exit status: 0 on success, 2 on any error (message on stderr names the file, key, expected vs found).
"""

import argparse
import json
import math
import os
import pickle
import sys
import tempfile
import types

EXIT_ERROR = 2
MISSING_DEPS = "pip install torch numpy"
SUPPORTED_FEET = ("LeftFoot", "RightFoot")
FIR = (0.25, 0.75, 0.75, 0.25)


class ConvertError(Exception):
    """An input problem; the message is shown to the user."""


# ---------------------------------------------------------------------------------------------------------------
# Hierarchy (copy of modi_py/hierarchy.py: official calculate_all_pooling_levels + neighbors_by_distance)
# ---------------------------------------------------------------------------------------------------------------

def _sequences(index, deg, children):
    if deg[index] == 0:
        return [[index]]
    out = [[index]] if (deg[index] > 1 and index != 0) else []
    for c in children[index]:
        sub = _sequences(c, deg, children)
        sub[0] = [index] + sub[0]
        out += sub
    return out


def _pool_one_level(parents):
    n = len(parents)
    deg = [0] * n
    children = [[] for _ in range(n)]
    for j in range(1, n):
        deg[parents[j]] += 1
        children[parents[j]].append(j)
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 4 * n + 100))
    edge_seqs = [list(zip(s[:-1], s[1:])) for s in _sequences(0, deg, children)]
    groups = {}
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
    new_id = {-1: -1, 0: 0}
    coarse, pool = [], []
    for edge in sorted(groups, key=lambda e: e[1]):
        if edge[1] != 0:
            new_id[edge[1]] = len(coarse)
        coarse.append(new_id[edge[0]])
        pool.append([e[1] for e in groups[edge]])
    return coarse, pool


def _neighbours(parents, feet):
    n = len(parents)
    glob = n
    children = [[] for _ in range(n)]
    for j in range(1, n):
        children[parents[j]].append(j)
    nb = [[j] + ([parents[j]] if parents[j] != -1 else []) + children[j] for j in range(n)]
    nb.append([glob] + nb[0])
    for r in list(nb[0]):
        nb[r].append(glob)
    for k, foot in enumerate(feet):
        nb.append([glob + 1 + k, foot])
        nb[foot].append(glob + 1 + k)
    return nb


def build_levels(parents, feet):
    """Hierarchy coarse -> fine as MODEL_FORMAT.md level dicts (without channels/frames)."""
    if not parents or parents[0] != -1 or any(not (0 <= p < i) for i, p in enumerate(parents) if i > 0):
        raise ConvertError(f"parents_with_root {parents}: expected parents[0] = -1 and 0 <= parents[i] < i")
    feet = sorted(feet)
    all_parents, all_pools = [list(parents)], []
    while len(all_parents[-1]) > 2:
        c, p = _pool_one_level(all_parents[-1])
        all_parents.append(c)
        all_pools.append(p)
    all_parents, all_pools = all_parents[::-1], [None] + all_pools[::-1]
    L = len(all_parents)
    feet_l = [None] * L
    feet_l[-1] = feet
    for l in range(L - 1, 0, -1):
        feet_l[l - 1] = [c for c, g in enumerate(all_pools[l]) if any(f in g for f in feet_l[l])]
    levels = []
    for l in range(L):
        sp = all_parents[l]
        glob = len(sp)
        pool = None
        if l > 0:
            pool = [list(g) for g in all_pools[l]] + [[len(all_parents[l])]]
            pool += [[len(all_parents[l]) + 1 + k] for k in range(len(feet_l[l - 1]))]
        levels.append({"entities": glob + 1 + len(feet_l[l]), "skeletal_parents": list(sp),
                       "global_position_entity": glob,
                       "contact_entities": [glob + 1 + k for k in range(len(feet_l[l]))],
                       "foot_entities": list(feet_l[l]), "neighbours": _neighbours(sp, feet_l[l]), "pool": pool})
    return levels


# ---------------------------------------------------------------------------------------------------------------
# Layer table (MODEL_FORMAT.md §2-3)
# ---------------------------------------------------------------------------------------------------------------

def layer_table(levels, channels):
    """[(our name, official prefix, kind, level, C, O, U)] in execution order."""
    out = [("conv1", "conv1", "keep", 0, channels[0], channels[0], 3),
           ("to_motion.0", "to_xyz1", "to_motion", 0, channels[0], 4, 1)]
    for l in range(1, len(levels)):
        n = 3 * (l - 1)
        out += [(f"convs.{n}", f"convs.{n}", "up", l, channels[l - 1], channels[l], 3),
                (f"convs.{n + 1}", f"convs.{n + 1}", "keep", l, channels[l], channels[l], 3),
                (f"convs.{n + 2}", f"convs.{n + 2}", "keep", l, channels[l], channels[l], 3),
                (f"to_motion.{l}", f"to_xyzs.{l - 1}", "to_motion", l, channels[l], 4, 1)]
    return out


def layer_edges(levels, kind, level):
    lv = levels[level]
    if kind == "keep":
        return [(j, i) for j, nb in enumerate(lv["neighbours"]) for i in nb]
    if kind == "to_motion":
        return [(j, j) for j in range(lv["entities"])]
    return [(f, c) for f in range(lv["entities"]) for c in range(len(lv["pool"])) if f in lv["pool"][c]]


def affectors(levels, kind, level):
    """Official mask rows: Ja entity -> its Jb entities (keep: neighbours, up: pool, to_motion: itself)."""
    lv = levels[level]
    if kind == "keep":
        return lv["neighbours"]
    if kind == "up":
        return lv["pool"]
    return [[j] for j in range(lv["entities"])]


def expected_shapes(levels, channels, frames0, latent, n_mlp):
    J = [lv["entities"] for lv in levels]
    exp = {}
    for k in range(1, n_mlp + 1):
        exp[f"style.{k}.weight"] = (latent, latent)
        exp[f"style.{k}.bias"] = (latent,)
    exp["input.input"] = (1, channels[0], J[0], frames0)
    for ours, p, kind, l, C, O, U in layer_table(levels, channels):
        ja, jb = (J[l - 1], J[l]) if kind == "up" else (J[l], J[l])
        exp[f"{p}.conv.weight"] = exp[f"{p}.conv.mask"] = (1, O, C, ja, jb, U)
        exp[f"{p}.conv.scale"] = (1, 1, 1, ja, 1, 1)
        exp[f"{p}.conv.modulation.weight"] = (C, latent)
        exp[f"{p}.conv.modulation.bias"] = (C,)
        if kind == "to_motion":
            exp[f"{p}.bias"] = (1, 4, 1, 1)
            if l > 0:
                exp[f"{p}.upsample.kernel"] = (1, 4)
                exp[f"{p}.skeleton_unpool.weight"] = (J[l], J[l - 1])
        else:
            exp[f"{p}.activate.bias"] = (O,)
        if kind == "up":
            exp[f"{p}.conv.blur.kernel"] = (1, 4)
    return exp


# ---------------------------------------------------------------------------------------------------------------
# Loading (restricted unpickling)
# ---------------------------------------------------------------------------------------------------------------

class _Stub:
    """Stand-in for a MoDi data class (e.g. `Motion.Quaternions`); keeps constructor args and pickled state and
    runs no code of its own."""

    def __init__(self, *args, **kwargs):
        self._args = args
        if args and hasattr(args[0], "shape"):
            self.qs = args[0]

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2 and isinstance(state[1], dict):
            state = dict(state[0] or {}, **state[1])
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self._state = state


_STUBS = {}

# The globals an official checkpoint or edge_rot_data.npy may name, and nothing else: a pickle can name ANY
# importable callable (os.system, builtins.eval, ...) and the unpickler would call it, so everything outside this
# list is refused by name before it is imported.
ALLOWED_GLOBALS = {
    ("collections", "OrderedDict"), ("argparse", "Namespace"), ("_codecs", "encode"),  # bytes of NumPy pickles
    ("torch._utils", "_rebuild_tensor"), ("torch._utils", "_rebuild_tensor_v2"), ("torch._utils", "_rebuild_parameter"),
    ("torch._utils", "_rebuild_parameter_with_state"), ("torch", "Size"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
}
ALLOWED_MODULE_DTYPES = ("numpy", "numpy.dtypes")  # numpy.dtypes.Float64DType etc. (NumPy >= 1.25 pickles)
TORCH_DTYPES = {"float16", "float32", "float64", "bfloat16", "int8", "int16", "int32", "int64", "uint8", "bool"}
# classes of the official MoDi code base that appear in its data files: rebuilt as inert `_Stub`s, never imported
STUB_MODULES = ("Motion", "motion_class", "utils.data")


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler for official MoDi files: resolves only `ALLOWED_GLOBALS` (tensors, storages, NumPy arrays and
    dtypes, OrderedDict, argparse.Namespace), maps MoDi's own data classes (`STUB_MODULES`, e.g.
    `Motion.Quaternions`) to inert `_Stub` subclasses, and refuses every other global with an UnpicklingError that
    names it."""

    def find_class(self, module, name):
        if module.startswith("numpy._core") and not _has_module("numpy._core"):
            module = module.replace("numpy._core", "numpy.core", 1)  # pickled by NumPy 2, loaded with NumPy 1
        if (module, name) in ALLOWED_GLOBALS or (module in ALLOWED_MODULE_DTYPES and name.endswith("DType")) or \
                (module == "torch" and (name in TORCH_DTYPES or name.endswith("Storage"))):
            return super().find_class(module, name)
        if any(module == m or module.startswith(m + ".") for m in STUB_MODULES):
            key = (module, name)
            if key not in _STUBS:
                _STUBS[key] = type(name, (_Stub,), {"__module__": module, "_stub_of": f"{module}.{name}"})
            return _STUBS[key]
        raise pickle.UnpicklingError(
            f"refusing to load global '{module}.{name}': an official MoDi file holds only tensors, NumPy arrays, "
            f"OrderedDict, argparse.Namespace and MoDi data classes ({', '.join(STUB_MODULES)})")


def _has_module(name):
    import importlib.util
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def _pickle_module():
    m = types.ModuleType("restricted_pickle")
    m.Unpickler = RestrictedUnpickler
    m.Pickler = pickle.Pickler
    m.load = lambda f, **kw: RestrictedUnpickler(f, **kw).load()
    m.dump = pickle.dump
    m.__version__ = "1"
    return m


def load_checkpoint(path, keys="g_ema, args, mean_joints, std_joints"):
    """torch.load of an official file through `RestrictedUnpickler`; `keys` names what the dict should hold (for
    the error message)."""
    import torch
    if not os.path.isfile(path):
        raise ConvertError(f"{path}: checkpoint file not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False, pickle_module=_pickle_module())
    except Exception as e:
        raise ConvertError(f"{path}: cannot read as a PyTorch checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(ckpt, dict):
        raise ConvertError(f"{path}: expected a dict with keys {keys}; found {type(ckpt).__name__}")
    return ckpt


def load_npy(path):
    """np.load of a .npy file; object arrays are unpickled with `RestrictedUnpickler`."""
    import numpy as np
    if not os.path.isfile(path):
        raise ConvertError(f"{path}: data file not found")
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                shape, fortran, dtype = np.lib.format._read_array_header(f, version)
            if dtype.hasobject:
                return RestrictedUnpickler(f, encoding="latin1").load()
        return np.load(path, allow_pickle=False)
    except ConvertError:
        raise
    except Exception as e:
        raise ConvertError(f"{path}: cannot read as a .npy file ({type(e).__name__}: {e})") from e


def _np(x):
    import numpy as np
    if hasattr(x, "detach"):
        return x.detach().cpu().double().numpy()
    return np.asarray(x)


def _strip(name):
    name = name.decode() if isinstance(name, bytes) else str(name)
    return name.split(":", 1)[1] if name.startswith("mixamorig:") else name


def read_topology(path, feet_names):
    """(names, parents, offsets_cm (J, 3), feet indices) from edge_rot_data.npy[0]."""
    import numpy as np
    data = load_npy(path)
    if isinstance(data, np.ndarray) and data.dtype == object and data.ndim == 0:
        data = data.item()
    try:
        first = data[0]
    except Exception:
        raise ConvertError(f"{path}: expected an array of per-clip dicts, found {type(data).__name__}")
    if not isinstance(first, dict):
        raise ConvertError(f"{path}: element [0] must be a dict, found {type(first).__name__}")
    need = ("names_with_root", "parents_with_root", "offsets_no_root", "offset_root")
    miss = [k for k in need if k not in first]
    if miss:
        raise ConvertError(f"{path}: element [0] lacks keys {miss} (found {sorted(first)})")
    names = [_strip(n) for n in list(first["names_with_root"])]
    parents = [int(p) for p in np.asarray(first["parents_with_root"]).reshape(-1)]
    off_nr = np.asarray(first["offsets_no_root"], dtype=np.float64)
    off_r = np.asarray(first["offset_root"], dtype=np.float64).reshape(-1)
    J = len(names)
    if len(parents) != J:
        raise ConvertError(f"{path}: names_with_root has {J} entries, parents_with_root {len(parents)}")
    if off_nr.shape != (J - 1, 3) or off_r.shape != (3,):
        raise ConvertError(f"{path}: offsets_no_root expected shape ({J - 1}, 3), found {off_nr.shape}; "
                           f"offset_root expected (3,), found {off_r.shape}")
    if len(set(names)) != J:
        raise ConvertError(f"{path}: joint names are not unique: {names}")
    miss = [f for f in feet_names if f not in names]
    if miss:
        raise ConvertError(f"{path}: foot joints {miss} not found in names_with_root {names}")
    offsets = np.concatenate([off_r[None], off_nr], 0)
    if not np.all(np.isfinite(offsets)):
        raise ConvertError(f"{path}: offsets contain NaN or infinity")
    return names, parents, offsets, sorted(names.index(f) for f in feet_names)


def check_args(args, path):
    """Reject unsupported training configurations (spec §3.0, §5.1)."""
    if args is None:
        raise ConvertError(f"{path}: key 'args' is missing (the training options are needed)")
    get = lambda k, d=None: getattr(args, k, args.get(k, d) if isinstance(args, dict) else d)  # noqa: E731
    probs = []
    want = [("skeleton", True), ("entity", "Edge"), ("glob_pos", True), ("foot", True), ("use_velocity", True),
            ("normalize", True), ("n_inplace_conv", 2)]
    for k, v in want:
        if get(k) != v:
            probs.append(f"args.{k}: expected {v!r}, found {get(k)!r}")
    if get("joints_pool", False):
        probs.append("args.joints_pool: expected False (the pooling architecture is not supported), found True")
    if not (get("conv3", False) or get("conv3fast", False)):
        probs.append("args.conv3 / args.conv3fast: expected one of them True, found neither")
    if get("rotation_repr", "quaternion") != "quaternion":
        probs.append(f"args.rotation_repr: expected 'quaternion', found {get('rotation_repr')!r}")
    if get("axis_up", 1) != 1:
        probs.append(f"args.axis_up: expected 1 (Y up), found {get('axis_up')!r}")
    if probs:
        raise ConvertError(f"{path}: unsupported training configuration: " + "; ".join(probs))
    return int(get("latent", 512) or 512), int(get("n_mlp", 8) or 8), get("path")


# ---------------------------------------------------------------------------------------------------------------
# Conversion
# ---------------------------------------------------------------------------------------------------------------

def convert(ckpt_path, data_path, fps=30.0, name=None, feet_names=SUPPORTED_FEET, key="g_ema", ckpt=None):
    """Returns (tensors: name -> float32 np array, meta dict). ckpt: the already loaded checkpoint dict of
    `ckpt_path` (loaded here when None)."""
    import numpy as np
    if ckpt is None:
        ckpt = load_checkpoint(ckpt_path)
    latent, n_mlp, train_path = check_args(ckpt.get("args"), ckpt_path)
    for k in (key, "mean_joints", "std_joints"):
        if k not in ckpt:
            raise ConvertError(f"{ckpt_path}: key '{k}' is missing (found keys {sorted(ckpt)})")
    sd = ckpt[key]
    if not isinstance(sd, dict):
        raise ConvertError(f"{ckpt_path}: '{key}' must be a state dict, found {type(sd).__name__}")
    sd = {k: _np(v) for k, v in sd.items()}
    names, parents, offsets, feet = read_topology(data_path, list(feet_names))
    levels = build_levels(parents, feet)
    L = len(levels)
    J = [lv["entities"] for lv in levels]
    # channels / frames from the shapes
    first = {"conv1.conv.weight": 6, "input.input": 4}
    first.update({f"convs.{3 * (l - 1)}.conv.weight": 6 for l in range(1, L)})
    bad = [f"{k} (expected a {nd}-D tensor, found {'missing' if k not in sd else sd[k].shape})"
           for k, nd in first.items() if k not in sd or sd[k].ndim != nd]
    if bad:
        raise ConvertError(f"{ckpt_path}: {key}: the {L}-level network of this skeleton needs: " + "; ".join(bad))
    channels = [int(sd["conv1.conv.weight"].shape[1])] + \
               [int(sd[f"convs.{3 * (l - 1)}.conv.weight"].shape[1]) for l in range(1, L)]
    frames0 = int(sd["input.input"].shape[3])
    frames = [frames0 * 2 ** l for l in range(L)]
    exp = expected_shapes(levels, channels, frames0, latent, n_mlp)
    probs = []
    for k, shp in exp.items():
        if k not in sd:
            probs.append(f"'{k}' missing (expected shape {shp})")
        elif tuple(sd[k].shape) != shp:
            probs.append(f"'{k}' expected shape {shp}, found {tuple(sd[k].shape)}")
    probs += [f"'{k}' unexpected (not part of the supported generator)" for k in sd if k not in exp]
    if probs:
        raise ConvertError(f"{ckpt_path}: {key} does not match the skeleton of {data_path} "
                           f"({len(names)} joints, J per level {J}): " + "; ".join(probs))
    # masks, kernels, unpool vs the hierarchy
    for ours, p, kind, l, C, O, U in layer_table(levels, channels):
        ja, jb = exp[f"{p}.conv.weight"][3:5]
        m = np.zeros((ja, jb))
        for a, bs in enumerate(affectors(levels, kind, l)):
            m[a, bs] = 1
        if not np.array_equal(sd[f"{p}.conv.mask"], np.broadcast_to(m[None, None, None, :, :, None],
                                                                     sd[f"{p}.conv.mask"].shape)):
            raise ConvertError(f"{ckpt_path}: {key}.{p}.conv.mask does not match the pooling hierarchy of "
                               f"{data_path} (expected entity mask {m.astype(int).tolist()})")
        for kk in (f"{p}.conv.blur.kernel", f"{p}.upsample.kernel"):
            if kk in sd and not np.allclose(sd[kk].reshape(-1), FIR, atol=1e-6):
                raise ConvertError(f"{ckpt_path}: {key}.{kk}: expected {list(FIR)}, found {sd[kk].reshape(-1)}")
        if kind == "to_motion" and l > 0:
            M = np.zeros((J[l], J[l - 1]))
            for c, g in enumerate(levels[l]["pool"]):
                M[g, c] = 1
            s = M.sum(1, keepdims=True)
            M = np.divide(M, s, out=np.zeros_like(M), where=s > 0)
            if not np.allclose(sd[f"{p}.skeleton_unpool.weight"], M, atol=1e-6):
                raise ConvertError(f"{ckpt_path}: {key}.{p}.skeleton_unpool.weight does not match the hierarchy")
    # normalisation
    Jf = J[-1]
    mean, std = np.asarray(ckpt["mean_joints"], np.float64), np.asarray(ckpt["std_joints"], np.float64)
    for nm, a in (("mean_joints", mean), ("std_joints", std)):
        if a.shape != (1, Jf, 4, 1):
            raise ConvertError(f"{ckpt_path}: '{nm}' expected shape (1, {Jf}, 4, 1), found {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ConvertError(f"{ckpt_path}: '{nm}' contains NaN or infinity")
    if np.any(std <= 0):
        raise ConvertError(f"{ckpt_path}: 'std_joints' must be > 0")
    # tensors
    out = {}
    for k in range(n_mlp):
        out[f"mapping.{k}.weight"] = sd[f"style.{k + 1}.weight"] * (0.01 / math.sqrt(latent))
        out[f"mapping.{k}.bias"] = sd[f"style.{k + 1}.bias"] * 0.01
    out["const"] = sd["input.input"][0]
    for ours, p, kind, l, C, O, U in layer_table(levels, channels):
        out[f"{ours}.modulation.weight"] = sd[f"{p}.conv.modulation.weight"] / math.sqrt(latent)
        out[f"{ours}.modulation.bias"] = sd[f"{p}.conv.modulation.bias"]
        eff = (sd[f"{p}.conv.weight"].astype(np.float64) * sd[f"{p}.conv.mask"] * sd[f"{p}.conv.scale"])[0]
        e = np.array(layer_edges(levels, kind, l)).reshape(-1, 2)
        a, b = (e[:, 1], e[:, 0]) if kind == "up" else (e[:, 0], e[:, 1])
        out[f"{ours}.weight"] = eff[:, :, a, b, :].transpose(2, 3, 0, 1)  # (O, C, E, U) -> (E, U, O, C)
        out[f"{ours}.bias"] = sd[f"{p}.bias"].reshape(-1) if kind == "to_motion" else sd[f"{p}.activate.bias"]
    tensors = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in out.items()}
    stem = os.path.splitext(os.path.basename(ckpt_path))[0]
    lv_json = [dict({"channels": channels[i], "frames": frames[i]}, **levels[i]) for i in range(L)]
    meta = {
        "format": "modi-model", "version": 1, "name": name or stem,
        "latent_dim": latent, "mapping_layers": n_mlp, "n_latent": 3 * (L - 1) + 2, "levels": lv_json,
        "skeleton": {"joint_names": names, "parents": parents, "offsets": offsets.tolist(), "offset_unit": "cm",
                     "up_axis": "y", "fps": float(fps), "foot_joints": [names[i] for i in feet]},
        "normalisation": {"mean": mean[0, :, :, 0].tolist(), "std": std[0, :, :, 0].tolist()},
        "provenance": {
            "source": f"official MoDi checkpoint {os.path.basename(ckpt_path)} (key {key})",
            "training_data": f"official MoDi training data ({os.path.basename(str(train_path or data_path))})",
            "licence": "weights from the official MoDi release (code MIT); check the terms of its training data "
                       "(Mixamo) before redistributing",
            "iterations": int(stem) if stem.isdigit() else 0,
            "notes": f"imported by import_official.py; topology from {os.path.basename(data_path)}[0]",
        },
    }
    return tensors, meta


# ---------------------------------------------------------------------------------------------------------------
# Encoder (official train_encoder.py checkpoint; MODEL_FORMAT.md §6; same rules as the package's reference converter)
# ---------------------------------------------------------------------------------------------------------------

BLUR_DOWN = (0.125, 0.375, 0.375, 0.125)


def d_class_expected(levels, channels, frames, keep_convs):
    """Official key -> (shape, entity-mask affectors or None), for every key of the official `Discriminator`
    class's trunk and tail (`convs.*`, `final_conv.*`, `final_linear.*`; spec §4.1, §5.3): the whole state dict of
    the discriminator (keep_convs 2), the encoder's without its latent predictor (keep_convs 1)."""
    L = len(levels)
    J = [lv["entities"] for lv in levels]
    C = channels
    exp = {}

    def conv(prefix, O, Ci, aff, ja, jb, U):
        exp[f"{prefix}.weight"] = exp[f"{prefix}.mask"] = ((O, Ci, ja, jb, U), aff)
        exp[f"{prefix}.scale"] = ((1, 1, ja, 1, 1), None)

    conv("convs.0.0", C[-1], 4, [[j] for j in range(J[-1])], J[-1], J[-1], 1)
    exp["convs.0.1.bias"] = ((C[-1],), None)
    for n, l in enumerate(range(L - 1, 0, -1), start=1):
        pool = levels[l]["pool"]
        for k in range(keep_convs):
            conv(f"convs.{n}.convs.{k}.0", C[l], C[l], levels[l]["neighbours"], J[l], J[l], 3)
            exp[f"convs.{n}.convs.{k}.1.bias"] = ((C[l],), None)
        exp[f"convs.{n}.convs.{keep_convs}.0.kernel"] = ((1, 4), None)
        conv(f"convs.{n}.convs.{keep_convs}.1", C[l - 1], C[l], pool, J[l - 1], J[l], 3)
        exp[f"convs.{n}.convs.{keep_convs}.2.bias"] = ((C[l - 1],), None)
        exp[f"convs.{n}.skip.0.kernel"] = ((1, 4), None)
        conv(f"convs.{n}.skip.1", C[l - 1], C[l], [[g[-1]] for g in pool], J[l - 1], J[l], 1)
    conv("final_conv.0", C[0], C[0] + 1, levels[0]["neighbours"], J[0], J[0], 3)
    exp["final_conv.1.bias"] = ((C[0],), None)
    exp["final_linear.0.weight"] = ((C[0], C[0] * J[0] * frames[0]), None)
    exp["final_linear.0.bias"] = ((C[0],), None)
    exp["final_linear.1.weight"] = ((1, C[0]), None)
    exp["final_linear.1.bias"] = ((1,), None)
    return exp


def encoder_expected(levels, channels, frames, keep_convs, hidden, out_dim, stop_level):
    """Official encoder key -> (shape, entity-mask affectors or None), for every key of the official
    Discriminator-as-encoder state dict (spec §4.1, §4.2, §5.3)."""
    J = [lv["entities"] for lv in levels]
    C = channels
    exp = d_class_expected(levels, channels, frames, keep_convs)
    S = stop_level
    exp["latent_predictor.linear1.weight"] = ((hidden, C[S] * J[S] * frames[S]), None)
    exp["latent_predictor.linear1.bias"] = ((hidden,), None)
    exp["latent_predictor.linear2.weight"] = ((out_dim, hidden), None)
    exp["latent_predictor.linear2.bias"] = ((out_dim,), None)
    return exp


def _arg(args, k, default=None):
    if isinstance(args, dict):
        return args.get(k, default)
    return getattr(args, k, default)


def _mask_of_n_frames(n):
    """train_encoder.py --n_frames: 0 = inversion (no mask), K > 0 = prefix of K frames, K < 0 = in-between."""
    try:
        n = int(n or 0)
    except (TypeError, ValueError):
        return "none"
    return "none" if n == 0 else (f"prefix:{n}" if n > 0 else f"inbetween:{-n}")


def _check_d_class_state(sd, exp, pre, what, against):
    """Every key and shape of an official Discriminator-class state dict `sd` (name -> float64 np array) against
    `exp` (`d_class_expected` / `encoder_expected`): nothing missing, nothing extra; then all values finite, every
    blur kernel [1,3,3,1]/8, every mask the hierarchy's entity mask and every scale 1/sqrt(C · |mask row| · U).
    pre: the message prefix (file: key); what: "encoder" / "discriminator"; against: what `exp` was built from."""
    import numpy as np
    probs = [f"'{k}' missing (expected shape {shp})" for k, (shp, _) in exp.items() if k not in sd]
    probs += [f"'{k}' expected shape {shp}, found {tuple(sd[k].shape)}" for k, (shp, _) in exp.items()
              if k in sd and tuple(sd[k].shape) != shp]
    probs += [f"'{k}' unexpected (not part of the official {what})" for k in sd if k not in exp]
    if probs:
        raise ConvertError(f"{pre} does not match {against}: " + "; ".join(probs))
    for k, (shp, aff) in exp.items():
        if not np.all(np.isfinite(sd[k])):
            raise ConvertError(f"{pre}.{k}: contains NaN or infinity")
        if k.endswith(".kernel") and not np.allclose(sd[k].reshape(-1), BLUR_DOWN, atol=1e-6):
            raise ConvertError(f"{pre}.{k}: expected {list(BLUR_DOWN)}, found {sd[k].reshape(-1).tolist()}")
        if k.endswith(".mask"):
            m = np.zeros(shp[2:4])
            for a, bs in enumerate(aff):
                m[a, bs] = 1
            if not np.array_equal(sd[k], np.broadcast_to(m[None, None, :, :, None], shp)):
                raise ConvertError(f"{pre}.{k} does not match the pooling hierarchy (expected entity mask "
                                   f"{m.astype(int).tolist()})")
            sk = k[:-len("mask")] + "scale"
            want = 1 / np.sqrt(shp[1] * m.sum(1) * shp[4])
            if not np.allclose(sd[sk].reshape(-1), want, rtol=1e-5, atol=0):
                raise ConvertError(f"{pre}.{sk}: expected 1/sqrt(C * |mask row| * U) = {want.tolist()}, found "
                                   f"{sd[sk].reshape(-1).tolist()}")


def _gathered(sd, prefix, edges):
    """Effective official conv weight `{prefix}.weight · mask · scale` (O, C, Ja, Jb, U), float64, gathered on the
    edges [(a, b) = (output entity, input entity)] -> (E, U, O, C) (MODEL_FORMAT.md §6)."""
    import numpy as np
    eff = sd[f"{prefix}.weight"].astype(np.float64) * sd[f"{prefix}.mask"] * sd[f"{prefix}.scale"]
    e = np.array(edges).reshape(-1, 2)
    return eff[:, :, e[:, 0], e[:, 1], :].transpose(2, 3, 0, 1)


def _d_trunk_to_modi(sd, levels, keep, stop_level, prefix):
    """Our `{prefix}.from_motion.*` and `{prefix}.down.{l}.*` tensors (§6/§7) of a checked official
    Discriminator-class state dict: the from-motion conv and the ResBlocks from level L-1 down to stop_level+1."""
    L = len(levels)
    J = [lv["entities"] for lv in levels]
    out = {f"{prefix}.from_motion.weight": _gathered(sd, "convs.0.0", [(j, j) for j in range(J[-1])]),
           f"{prefix}.from_motion.bias": sd["convs.0.1.bias"]}
    for n, l in enumerate(range(L - 1, stop_level, -1), start=1):
        lv = levels[l]
        for k in range(keep):
            out[f"{prefix}.down.{l}.keep.{k}.weight"] = _gathered(
                sd, f"convs.{n}.convs.{k}.0", [(j, i) for j, nb in enumerate(lv["neighbours"]) for i in nb])
            out[f"{prefix}.down.{l}.keep.{k}.bias"] = sd[f"convs.{n}.convs.{k}.1.bias"]
        out[f"{prefix}.down.{l}.conv.weight"] = _gathered(
            sd, f"convs.{n}.convs.{keep}.1", [(c, f) for c, g in enumerate(lv["pool"]) for f in g])
        out[f"{prefix}.down.{l}.conv.bias"] = sd[f"convs.{n}.convs.{keep}.2.bias"]
        out[f"{prefix}.down.{l}.skip.weight"] = _gathered(sd, f"convs.{n}.skip.1",
                                                          [(c, g[-1]) for c, g in enumerate(lv["pool"])])
    return out


def convert_encoder(enc_path, levels, frames, latent, n_latent):
    """Official encoder checkpoint -> (tensors `encoder.*`: name -> float64 np array, the metadata "encoder"
    object), for the generator with these levels (MODEL_FORMAT.md dicts), frames, latent size and W+ rows."""
    import numpy as np
    ckpt = load_checkpoint(enc_path, keys="e, e_optim, args (an official train_encoder.py checkpoint)")
    if "e" not in ckpt:
        kind = ""
        if "g_ema" in ckpt or "d" in ckpt:
            kind = (": this is a generator/discriminator checkpoint of train.py (give it as --ckpt), not an "
                    "encoder checkpoint of train_encoder.py")
        raise ConvertError(f"{enc_path}: key 'e' is missing (found keys {sorted(ckpt)}){kind}")
    sd = ckpt["e"]
    if not isinstance(sd, dict):
        raise ConvertError(f"{enc_path}: 'e' must be a state dict, found {type(sd).__name__}")
    sd = {k: _np(v) for k, v in sd.items()}
    args = ckpt.get("args")
    L = len(levels)
    J = [lv["entities"] for lv in levels]
    pre = f"{enc_path}: e"
    if "latent_predictor.linear1.weight" not in sd or "latent_predictor.linear2.weight" not in sd:
        what = ""
        if "convs.1.convs.2.0.kernel" in sd or "final_linear.1.weight" in sd:
            what = (": this is a discriminator state dict (no latent_predictor), not an encoder of "
                    "train_encoder.py")
        k = "latent_predictor.linear1.weight" if "latent_predictor.linear1.weight" not in sd else \
            "latent_predictor.linear2.weight"
        raise ConvertError(f"{pre}: key '{k}' missing{what}")
    a_latent = _arg(args, "latent")
    if a_latent is not None and int(a_latent) != latent:
        raise ConvertError(f"{enc_path}: args.latent: expected {latent} (the generator's latent size), "
                           f"found {a_latent}")
    keep = next((k for k in range(8) if f"convs.1.convs.{k}.0.kernel" in sd), None)
    if keep is None:
        raise ConvertError(f"{pre}: no blur kernel 'convs.1.convs.K.0.kernel' (K < 8) in the first residual block: "
                           f"not an official encoder of this {L}-level skeleton")
    C = [0] * L
    first = ["convs.0.0.weight"] + [f"convs.{n}.convs.{keep}.1.weight" for n in range(1, L)]
    bad = [f"'{k}' ({'missing' if k not in sd else 'found shape ' + str(tuple(sd[k].shape))}, expected 5-D)"
           for k in first if k not in sd or sd[k].ndim != 5]
    if bad:
        raise ConvertError(f"{pre}: the {L}-level encoder of this skeleton needs: " + "; ".join(bad))
    C[-1] = int(sd["convs.0.0.weight"].shape[0])
    for n, l in enumerate(range(L - 1, 0, -1), start=1):
        C[l - 1] = int(sd[f"convs.{n}.convs.{keep}.1.weight"].shape[0])
    w1, w2 = sd["latent_predictor.linear1.weight"], sd["latent_predictor.linear2.weight"]
    if w1.ndim != 2 or w2.ndim != 2:
        raise ConvertError(f"{pre}: latent_predictor weights must be 2-D, found {w1.shape} and {w2.shape}")
    hidden, in_dim = (int(v) for v in w1.shape)
    if int(w2.shape[0]) != n_latent * latent:
        raise ConvertError(f"{pre}: 'latent_predictor.linear2.weight' expected shape ({n_latent * latent}, "
                           f"{hidden}) (the generator's n_latent {n_latent} x latent {latent}), found "
                           f"{tuple(w2.shape)}")
    fits = [s for s in range(L) if C[s] * J[s] * frames[s] == in_dim]
    idx = _arg(args, "encoder_latent_rec_idx")
    if idx is not None:
        S = L - int(idx)
        if S not in fits:
            exp_in = C[S] * J[S] * frames[S] if 0 <= S < L else "n/a"
            raise ConvertError(f"{pre}: 'latent_predictor.linear1.weight' expected input size {exp_in} "
                               f"(args.encoder_latent_rec_idx {idx} -> level {S}: C*J*T), found {in_dim}")
    elif len(fits) != 1:
        raise ConvertError(f"{pre}: 'latent_predictor.linear1.weight' input size {in_dim} fits levels {fits} "
                           "(C*J*T) and args.encoder_latent_rec_idx is missing")
    else:
        S = fits[0]
    exp = encoder_expected(levels, C, frames, keep, hidden, n_latent * latent, S)
    _check_d_class_state(sd, exp, pre, "encoder", f"the generator's skeleton (J per level {J}) and the encoder "
                         f"channels {C} read from its weights")
    out = _d_trunk_to_modi(sd, levels, keep, S, "encoder")
    out["encoder.predictor.0.weight"] = w1.astype(np.float64) / math.sqrt(in_dim)
    out["encoder.predictor.0.bias"] = sd["latent_predictor.linear1.bias"]
    out["encoder.predictor.1.weight"] = w2.astype(np.float64) / math.sqrt(hidden)
    out["encoder.predictor.1.bias"] = sd["latent_predictor.linear2.bias"]
    stem = os.path.splitext(os.path.basename(enc_path))[0]
    existing = _arg(args, "ckpt_existing")
    meta = {"channels": C, "stop_level": S, "keep_convs": keep, "hidden": hidden, "n_latent": n_latent,
            "training": {"iterations": int(stem) if stem.isdigit() else 0,
                         "mask": _mask_of_n_frames(_arg(args, "n_frames", 0)),
                         "data": "official MoDi training data",
                         "notes": f"imported by import_official.py from {os.path.basename(enc_path)} (official "
                                  f"train_encoder.py, latent_rec_idx {L - S}"
                                  + (f", generator {os.path.basename(str(existing))}" if existing else "") + ")"}}
    return out, meta


# ---------------------------------------------------------------------------------------------------------------
# Discriminator (the official train.py checkpoint's 'd'; MODEL_FORMAT.md §7; same rules as the package's reference
# converter)
# ---------------------------------------------------------------------------------------------------------------

STDDEV_GROUP = 4  # the official Discriminator's minibatch-stddev group (a constructor default, not in the state dict)


def convert_discriminator(ckpt_path, ckpt, levels, frames, key="d"):
    """The official discriminator state dict `ckpt[key]` of the train.py checkpoint read from `ckpt_path` ->
    (tensors `discriminator.*`: name -> float64 np array, the metadata "discriminator" object), for the generator
    with these levels (MODEL_FORMAT.md dicts) and frames. The structure is read from the weight names and shapes
    (keep convs per block = the index of convs.1's blur kernel, channels from the conv weights); every key and
    shape, mask, scale and blur kernel is checked against the hierarchy."""
    import numpy as np
    if key not in ckpt:
        kind = ""
        if "e" in ckpt:
            kind = (": this is an encoder checkpoint of train_encoder.py (give it as --encoder); the discriminator "
                    "is in the train.py checkpoint")
        raise ConvertError(f"{ckpt_path}: key '{key}' (the discriminator state dict that --discriminator imports) "
                           f"is missing (found keys {sorted(ckpt)}){kind}")
    sd = ckpt[key]
    if not isinstance(sd, dict):
        raise ConvertError(f"{ckpt_path}: '{key}' must be a state dict, found {type(sd).__name__}")
    sd = {k: _np(v) for k, v in sd.items()}
    pre = f"{ckpt_path}: {key}"
    L = len(levels)
    J = [lv["entities"] for lv in levels]
    lp = sorted(k for k in sd if k.startswith("latent_predictor."))
    if lp:
        raise ConvertError(f"{pre}: unexpected keys {lp} (this looks like an encoder state dict, train_encoder.py's "
                           "'e', not the discriminator of train.py)")
    keep = next((k for k in range(8) if f"convs.1.convs.{k}.0.kernel" in sd), None)
    if keep is None:
        raise ConvertError(f"{pre}: no blur kernel 'convs.1.convs.K.0.kernel' (K < 8) in the first residual block: "
                           f"not an official discriminator of this {L}-level skeleton")
    first = ["convs.0.0.weight"] + [f"convs.{n}.convs.{keep}.1.weight" for n in range(1, L)]
    bad = [f"'{k}' ({'missing' if k not in sd else 'found shape ' + str(tuple(sd[k].shape))}, expected 5-D)"
           for k in first if k not in sd or sd[k].ndim != 5]
    if bad:
        raise ConvertError(f"{pre}: the {L}-level discriminator of this skeleton needs: " + "; ".join(bad))
    C = [0] * L
    C[-1] = int(sd["convs.0.0.weight"].shape[0])
    for n, l in enumerate(range(L - 1, 0, -1), start=1):
        C[l - 1] = int(sd[f"convs.{n}.convs.{keep}.1.weight"].shape[0])
    exp = d_class_expected(levels, C, frames, keep)
    _check_d_class_state(sd, exp, pre, "discriminator", f"the generator's skeleton (J per level {J}, frames "
                         f"{frames}) and the discriminator channels {C} read from its weights")
    out = _d_trunk_to_modi(sd, levels, keep, 0, "discriminator")
    out["discriminator.final_conv.weight"] = _gathered(
        sd, "final_conv.0", [(j, i) for j, nb in enumerate(levels[0]["neighbours"]) for i in nb])
    out["discriminator.final_conv.bias"] = sd["final_conv.1.bias"]
    for k in (0, 1):
        w = sd[f"final_linear.{k}.weight"].astype(np.float64)
        out[f"discriminator.final_linear.{k}.weight"] = w / math.sqrt(w.shape[1])
        out[f"discriminator.final_linear.{k}.bias"] = sd[f"final_linear.{k}.bias"]
    stem = os.path.splitext(os.path.basename(ckpt_path))[0]
    args = ckpt.get("args")
    train_path = _arg(args, "path")
    meta = {"channels": C, "keep_convs": keep, "stddev_group": STDDEV_GROUP,
            "training": {"iterations": int(stem) if stem.isdigit() else 0,
                         "data": "official MoDi training data"
                                 + (f" ({os.path.basename(str(train_path))})" if train_path else ""),
                         "notes": f"imported by import_official.py from {os.path.basename(ckpt_path)} (official "
                                  f"train.py, key {key})"}}
    return out, meta


def content_version(meta):
    """The lowest format version that holds the metadata's content (model_format.content_version): 4 with
    `time_padding` (never written here: official generators pad with zeros), else 3 with a discriminator, else 2
    with an encoder, else 1."""
    if "time_padding" in meta:
        return 4
    if meta.get("discriminator") is not None:
        return 3
    if meta.get("encoder") is not None:
        return 2
    return 1


def write_safetensors(path, tensors, metadata):
    """Write a safetensors file by hand (F32 only), atomically."""
    import numpy as np
    header, blobs, off = {}, [], 0
    for k in sorted(tensors):
        a = np.ascontiguousarray(tensors[k], dtype="<f4")
        raw = a.tobytes()
        header[k] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(raw)]}
        blobs.append(raw)
        off += len(raw)
    header["__metadata__"] = {k: str(v) for k, v in metadata.items()}
    hb = json.dumps(header, separators=(",", ":")).encode("utf-8")
    hb += b" " * ((8 - len(hb) % 8) % 8)
    # Atomic write (temp file in the same folder, fsync, rename; removed on failure). The package's other writers
    # share one implementation, atomic.py beside this file; this script keeps its own copy because it must stay
    # self-contained (the Rust CLI embeds it and runs it alone from a temporary folder).
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".safetensors", dir=d)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the result the usual permissions
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(len(hb).to_bytes(8, "little"))
            f.write(hb)
            for raw in blobs:
                f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def main(argv=None):
    ap = argparse.ArgumentParser(description="Import an official MoDi checkpoint into a modi-model safetensors file.")
    ap.add_argument("--ckpt", required=True, help="official checkpoint (.pt) written by MoDi's train.py")
    ap.add_argument("--data", required=True, help="the edge_rot_data.npy the model was trained on (topology)")
    ap.add_argument("--out", required=True, help="output .safetensors path")
    ap.add_argument("--fps", type=float, default=30.0, help="frame rate stored in the metadata (default 30)")
    ap.add_argument("--name", default=None, help="model name (default: checkpoint file stem)")
    ap.add_argument("--feet", default=",".join(SUPPORTED_FEET), help="foot joint names (default LeftFoot,RightFoot)")
    ap.add_argument("--key", default="g_ema", help="generator state dict key in the checkpoint (default g_ema)")
    ap.add_argument("--encoder", default=None, metavar="E.pt",
                    help="also import this official train_encoder.py checkpoint as the file's encoder section "
                         "(metadata version 2)")
    ap.add_argument("--discriminator", action="store_true",
                    help="also import the checkpoint's discriminator (its 'd' state dict) as the file's "
                         "discriminator section (metadata version 3)")
    a = ap.parse_args(argv)
    try:
        import numpy as np
        import torch  # noqa: F401
    except ImportError:
        print("error: import_official.py needs PyTorch and NumPy to read official checkpoints. Install them with:",
              file=sys.stderr)
        print(MISSING_DEPS, file=sys.stderr)
        return EXIT_ERROR
    try:
        if not (a.fps > 0 and math.isfinite(a.fps)):
            raise ConvertError(f"--fps must be a positive number, found {a.fps}")
        feet = [f.strip() for f in a.feet.split(",") if f.strip()]
        ckpt = load_checkpoint(a.ckpt)
        tensors, meta = convert(a.ckpt, a.data, fps=a.fps, name=a.name, feet_names=feet, key=a.key, ckpt=ckpt)
        levels = [{k: v for k, v in lv.items() if k not in ("channels", "frames")} for lv in meta["levels"]]
        frames = [lv["frames"] for lv in meta["levels"]]
        if a.discriminator:
            d_t, d_meta = convert_discriminator(a.ckpt, ckpt, levels, frames)
        del ckpt  # the official file also holds g, the optimisers, ...: free them before the encoder is loaded
        if a.encoder is not None:
            enc_t, enc_meta = convert_encoder(a.encoder, levels, frames, meta["latent_dim"], meta["n_latent"])
            tensors.update({k: np.ascontiguousarray(v, dtype=np.float32) for k, v in enc_t.items()})
            meta["encoder"] = enc_meta
        if a.discriminator:
            tensors.update({k: np.ascontiguousarray(v, dtype=np.float32) for k, v in d_t.items()})
            meta["discriminator"] = d_meta
        meta["version"] = content_version(meta)
        out_dir = os.path.dirname(os.path.abspath(a.out))
        if not os.path.isdir(out_dir):
            raise ConvertError(f"{a.out}: output folder {out_dir} does not exist")
        write_safetensors(a.out, tensors, {"modi": json.dumps(meta, allow_nan=False)})
    except ConvertError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as e:
        print(f"error: {e.filename or a.out}: {e.strerror or e}", file=sys.stderr)
        return EXIT_ERROR
    n = sum(int(t.size) for t in tensors.values())
    print(f"wrote {a.out}: {len(tensors)} tensors, {n} floats, J per level "
          f"{[lv['entities'] for lv in meta['levels']]}, channels {[lv['channels'] for lv in meta['levels']]}"
          + (f"; encoder channels {meta['encoder']['channels']}, stop level {meta['encoder']['stop_level']}, "
             f"hidden {meta['encoder']['hidden']}" if a.encoder is not None else "")
          + (f"; discriminator channels {meta['discriminator']['channels']}, keep convs "
             f"{meta['discriminator']['keep_convs']}, stddev group {meta['discriminator']['stddev_group']}"
             if a.discriminator else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
