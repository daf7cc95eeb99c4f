"""MDM's results.npy: one sample of a text-to-motion output (SMPL joints, y up, 20 fps).

The file is a pickle. It is never given to `np.load(allow_pickle=True)`: the .npy header is
parsed as a literal, and the payload is unpickled by `gmt_play.motion.formats.safe_pickle`
(data only; any other global refused before it is called).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gmt_play.motion.errors import MotionFormatError
from gmt_play.motion.formats.safe_npz import read_npy_header
from gmt_play.motion.formats.safe_pickle import safe_loads
from gmt_play.motion.validate import DEFAULT_LIMITS, Limits, check_file_size, check_frames
from gmt_play.retarget.formats.common import MDM_FPS, finish_human, float_array
from gmt_play.retarget.human import HumanMotion, y_up_to_z_up
from gmt_play.retarget.skeletons import SMPL22


def _mdm_int(path: str | Path, d: dict, key: str, default: int) -> int:
    value = d.get(key, default)
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise MotionFormatError(path, key, f"expected a whole number >= 1, got {value!r}")
    return int(value)


def read_mdm(path: str | Path, sample: int = 0, repetition: int = 0, limits: Limits = DEFAULT_LIMITS) -> HumanMotion:
    """One sample of MDM's results.npy: `motion` (N, 22, 3, T) metres y up at 20 fps, N =
    num_samples * num_repetitions, sample index `repetition * num_samples + sample`; only the first
    `lengths[index]` frames are kept and the text prompt becomes `description`."""
    size = check_file_size(path, limits)
    data = Path(path).read_bytes()
    header = read_npy_header(path, data)
    if header.dtype != np.dtype(object) or header.shape != ():
        raise MotionFormatError(
            path,
            "npy header",
            f"expected MDM results.npy (a dict saved with np.save: object dtype, shape ()), got dtype "
            f"{header.dtype} shape {header.shape}"
            + (" (HumanML3D joints? use read_humanml3d)" if header.dtype.kind == "f" else ""),
        )
    obj = safe_loads(data[header.data_offset :], path, limits)  # refuses any non-data global; runs nothing
    d = obj.item() if isinstance(obj, np.ndarray) and obj.dtype == object and obj.size == 1 else obj
    if not isinstance(d, dict):
        raise MotionFormatError(path, None, f"expected a dict (motion, text, lengths, ...), got {type(d).__name__}")
    if "motion" not in d:
        raise MotionFormatError(path, "motion", f"missing (found keys {sorted(map(str, d))})")
    motion = float_array(path, "motion", d["motion"], "(N, 22, 3, T)")
    if motion.ndim != 4 or motion.shape[1:3] != (22, 3) or motion.shape[3] < 1:
        raise MotionFormatError(
            path,
            "motion",
            f"expected shape (N, 22, 3, T) joint positions (MDM's xyz output), got {motion.shape}",
        )
    n_total, T = motion.shape[0], motion.shape[3]
    check_frames(path, "motion", T, limits)
    num_reps = _mdm_int(path, d, "num_repetitions", 1)
    num_samples = _mdm_int(path, d, "num_samples", max(n_total // num_reps, 1))
    if num_samples * num_reps != n_total:
        raise MotionFormatError(
            path, "motion", f"holds {n_total} clips, expected num_samples·num_repetitions = {num_samples}·{num_reps}"
        )
    if not 0 <= sample < num_samples:
        raise MotionFormatError(
            path, "num_samples", f"sample {sample} asked for; the file has samples 0..{num_samples - 1}"
        )
    if not 0 <= repetition < num_reps:
        raise MotionFormatError(
            path, "num_repetitions", f"repetition {repetition} asked for; the file has repetitions 0..{num_reps - 1}"
        )
    index = repetition * num_samples + sample

    lengths = np.asarray(d.get("lengths", np.full(n_total, T))).reshape(-1)
    if lengths.shape != (n_total,) or lengths.dtype.kind not in "iu":
        raise MotionFormatError(
            path, "lengths", f"expected {n_total} whole numbers, got {lengths.dtype} {lengths.shape}"
        )
    length = int(lengths[index])
    if not 1 <= length <= T:
        raise MotionFormatError(path, "lengths", f"lengths[{index}] = {length}, expected 1..{T} (the motion's frames)")

    texts = d.get("text", [])
    texts = list(texts) if isinstance(texts, (list, tuple, np.ndarray)) else []
    # MDM repeats the prompt list once per repetition; accept one prompt per sample too.
    text = texts[index] if len(texts) == n_total else texts[sample] if len(texts) == num_samples else ""

    positions = y_up_to_z_up(motion[index].transpose(2, 0, 1)[:length])
    meta = {
        "format": "mdm", "up": "y", "unit_m": 1.0, "unit_source": "format (metres)", "skeleton": SMPL22.name,
        "sample": sample, "repetition": repetition, "index": index,
        "num_samples": num_samples, "num_repetitions": num_reps, "file_bytes": size,
    }  # fmt: skip
    return finish_human(
        path, positions, list(SMPL22.joint_names), list(SMPL22.parents), SMPL22.canonical_indices(), MDM_FPS,
        meta, name=f"{Path(path).stem}_s{sample}_r{repetition}", description=str(text), limits=limits,
    )  # fmt: skip
