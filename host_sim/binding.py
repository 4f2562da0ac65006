"""ctypes binding of the generated firmware library (build/firmware/<dtype>/libpolicy.so).

The one binding used by the parity harness (host_sim/parity.py), the evaluation suite and the
benchmarks. It mirrors firmware_c/policy.h function for function; every method takes numpy
arrays of many observations: the deterministic entries make one C call per batch (the *_batch
functions), the per-row C entries (policy_raw_from_f32, policy_sample_*: the library has no batch
form) are looped through lean address-only prototypes. Every C error status becomes a Python
exception that names the code (policy_status_str).

    from host_sim.binding import Policy, PRNGState
    pol = Policy("build/firmware/int8")          # folder with libpolicy.so + policy_weights.h + policy_model.json
    pol.check_model("build/model/policy.onnx")   # the build was generated from this model (sha256, shapes)
    a = pol.decide_f32(obs)                      # obs (B, 18) px / degrees (float32) -> actions (B,) int64
    a, out = pol.forward_f32(obs)                # + last-layer outputs (B, 3): int32 (int builds) / float32
    a, out = pol.forward_raw(raw)                # raw (B, 18) int16: px, centidegrees
    raw, sanitized = pol.raw_from_f32(obs)       # the float entry's conversion (B, 18) int16, (B,) bool
    rng = PRNGState(12345)                       # caller-held xorshift32 state (nonzero)
    a, probs_q16 = pol.sample_raw(raw, rng)      # one PRNG step per row, rows in order; rng advanced
    act = pol.sim_policy()                       # callable(poses (B,3), obs (B,18)) -> actions (B,), for
                                                 # world.sim.rollout / rollout_batch (float entry)

Short-memory builds (POLICY_N_PREV k > 0; inputs 18 sensors + 3k one-hots): the entries above take
the full (B, 18 + 3k) vectors; the step API takes the 18 sensors and a caller-held memory:
    mem = pol.memory(B)                          # PolicyMemory: B policy_memory_t, all "none"
    a = pol.step_f32_batch(mem, obs)             # obs (B, 18) -> actions (B,); mem shifted in place
    a = pol.step_raw_batch(mem, raw)             # raw (B, 18) int16
    a = pol.step_raw(mem, raw, Shield(10, 12, 4))  # policy_step_shielded_raw per robot (shield None: policy_step_raw)
    act = pol.sim_policy()                       # CMemoryPolicy: reset(n) + __call__(poses, obs (B,18)[, idx])
    states = prng_states(7, range(B))            # uint32 (B,): one xorshift32 state per robot
    a = pol.step_sample_f32_batch(mem, obs, states, shield=None)   # drawn actions; mem and states advanced
    act = CSampledPolicy(pol, shield=None, seed=7)                 # the same, stateful, for closed loop
Memoryless builds have the same step API (it just decides; mem.prev[:, 0] records the last action).

Shape/version constants: the library exports no query function for them, so they are read from
the generated policy_weights.h (#define POLICY_*) and policy_model.json next to the .so, checked
against each other, against the contract version this binding implements, and (probe=True, the
default) against the library itself: a few fixed vectors run through the C and the numpy
emulator must agree bit for bit (int builds) / to 1e-4 (float32), which catches a .so that was
built from another header than the one beside it.
"""
from __future__ import annotations

import ctypes as C
import json
import re
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from export import emulator as emu
from export.build import ManifestError, verify_set
from export.contract import ACTION_LABELS, MEM_NONE, N_ACTIONS, N_RANGES, N_SENSORS, PHI_UNIT
from world.fileio import sha256_file

CONTRACT_VERSION = 2  # firmware_c/policy.h POLICY_API_CONTRACT_VERSION this binding implements
DTYPES = ("int8", "int16", "float32")

# policy_status_t (firmware_c/policy.h); checked against policy_status_str at load.
POLICY_OK, POLICY_OK_SANITIZED, POLICY_ERR_NULL, POLICY_ERR_RNG_STATE = 0, 1, 2, 3
STATUS_NAMES = ("POLICY_OK", "POLICY_OK_SANITIZED", "POLICY_ERR_NULL", "POLICY_ERR_RNG_STATE")
STATUS_MEANING = {
    POLICY_ERR_NULL: "a required pointer argument was NULL; nothing written",
    POLICY_ERR_RNG_STATE: "*rng_state was 0 (a fixed point of xorshift32); seed the PRNGState with a nonzero value",
}


class BindingError(RuntimeError):
    """The library, its generated files and/or the model do not fit together; the message says what to run."""


class PolicyStatusError(RuntimeError):
    """A C call returned an error status. Attributes: function, status (int), name (policy_status_str)."""

    def __init__(self, function: str, status: int, name: str) -> None:
        self.function, self.status, self.name = function, int(status), name
        meaning = STATUS_MEANING.get(int(status), "not a documented status of policy.h")
        super().__init__(f"{function} returned {status} ({name}): {meaning}")


class PolicySanitizedWarning(UserWarning):
    """A call returned POLICY_OK_SANITIZED (some input was clamped/wrapped); the decision was still made."""



class PolicyMemory:
    """n caller-held policy_memory_t of one build, as a C-contiguous uint8 array prev (n, max(n_prev, 1)):
    prev[i, j] = a_{t-1-j} of robot i (0..2) or MEM_NONE. The C step entries update it in place."""

    def __init__(self, n: int, n_prev: int) -> None:
        if int(n) < 0:
            raise ValueError(f"PolicyMemory: n={n} robots, expected >= 0")
        self.n_prev = int(n_prev)
        self.prev = np.full((int(n), max(self.n_prev, 1)), MEM_NONE, dtype=np.uint8)

    def __len__(self) -> int:
        return self.prev.shape[0]

    def reset(self, rows=None) -> None:
        """Every robot (rows None) or the given rows (indices / bool mask) back to "no previous action"."""
        if rows is None:
            self.prev[:] = MEM_NONE
        else:
            self.prev[rows] = MEM_NONE

    def __repr__(self) -> str:
        return f"PolicyMemory(n={len(self)}, n_prev={self.n_prev})"


class PRNGState:
    """Caller-held xorshift32 state for the stochastic entries (advanced by one step per sampled row)."""

    def __init__(self, seed: int) -> None:
        seed = int(seed)
        if not 0 <= seed <= 0xFFFFFFFF:
            raise ValueError(f"PRNG seed {seed} is not a uint32 (0 <= seed < 2^32; 0 itself is rejected by the C)")
        self._c = C.c_uint32(seed)

    @property
    def value(self) -> int:
        return int(self._c.value)

    @value.setter
    def value(self, v: int) -> None:
        self._c.value = int(v) & 0xFFFFFFFF

    def __repr__(self) -> str:
        return f"PRNGState(0x{self.value:08x})"


def prng_seed(seed: int, index: int) -> int:
    """The seed rule of the sampled closed-loop policies (CSampledPolicy, host_sim.evaluate's ~sample):
    robot / episode `index` under base `seed` starts from the xorshift32 state
    np.random.SeedSequence([seed, index]).generate_state(1)[0] (uint32), 0 replaced by 1."""
    v = int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, np.uint32)[0])
    return v or 1


def prng_states(seed: int, indices) -> np.ndarray:
    """uint32 (len(indices),) states, prng_seed(seed, i) for each i: the rng_states of the step_sample_* entries."""
    return np.array([prng_seed(seed, i) for i in indices], dtype=np.uint32)


ESCAPE_STATE = np.dtype([("rng", "<u4"), ("stall", "<u2"), ("left", "<u2")])  # policy_escape_state_t


def escape_states(seed: int, indices) -> np.ndarray:
    """policy_escape_state_t (len(indices),) at the start of an episode: rng prng_seed(seed, i), no stall,
    no window (policy_escape_reset); the states of the step_escape_* entries (a structured ESCAPE_STATE array)."""
    idx = list(indices)
    st = np.zeros(len(idx), dtype=ESCAPE_STATE)
    st["rng"] = prng_states(seed, idx)
    return st


def parse_header(path: str | Path) -> dict[str, int | float | str]:
    """The `#define POLICY_* value` constants of a generated policy_weights.h (declarations part only)."""
    text = Path(path).read_text()
    head = text.split("#endif /* POLICY_WEIGHTS_H */")[0]
    out: dict[str, int | float | str] = {}
    for m in re.finditer(r"^#define[ \t]+(POLICY_\w+)[ \t]+([^\n]+?)[ \t]*(?:/\*[^\n]*\*/)?[ \t]*$", head, flags=re.M):
        name, v = m.group(1), m.group(2).strip()
        if v.startswith('"') and v.endswith('"'):
            out[name] = v[1:-1]
            continue
        v = v.strip("()")
        try:
            out[name] = int(v)
        except ValueError:
            try:
                out[name] = float(v)
            except ValueError:
                out[name] = v
    return out


# ctypes types
_I16P, _F32P, _U8P = C.POINTER(C.c_int16), C.POINTER(C.c_float), C.POINTER(C.c_uint8)
_I32P, _U32P = C.POINTER(C.c_int32), C.POINTER(C.c_uint32)


KERNELS_H = Path(__file__).resolve().parent.parent / "firmware_c" / "policy_kernels.h"
_CT = {"int8_t": C.c_int8, "int16_t": C.c_int16, "int32_t": C.c_int32, "uint8_t": C.c_uint8,
       "uint32_t": C.c_uint32}


def qparams_struct(kernels_h: Path = KERNELS_H) -> type:
    """ctypes mirror of policy_fc_q_params_t, read from firmware_c/policy_kernels.h (internal, may change)."""
    text = Path(kernels_h).read_text()
    m = re.search(r"typedef struct policy_fc_q_params \{(.*?)\} policy_fc_q_params_t;", text, flags=re.S)
    if not m:
        raise BindingError(f"{kernels_h}: no policy_fc_q_params_t typedef: update host_sim/binding.py run_layers")
    fields = []
    for line in m.group(1).splitlines():
        line = line.split("/*")[0].strip()
        if not line:
            continue
        f = re.fullmatch(r"(?:const\s+)?(\w+)\s*(\*?)\s*(\w+);", line)
        if not f or f.group(1) not in _CT:
            raise BindingError(f"{kernels_h}: field {line!r} of policy_fc_q_params_t is not understood by "
                               "host_sim/binding.py run_layers")
        t = _CT[f.group(1)]
        fields.append((f.group(3), C.POINTER(t) if f.group(2) else t))
    return type("policy_fc_q_params_t", (C.Structure,), {"_fields_": fields})


class Policy:
    """One generated firmware build, loaded from its folder (or the path of its libpolicy.so).

    on_sanitized: what a POLICY_OK_SANITIZED return does: "ignore" (default; the C's documented
    bad-input result is used), "warn" (PolicySanitizedWarning) or "raise" (ValueError).
    """

    def __init__(self, fw_dir: str | Path, probe: bool = True, on_sanitized: str = "ignore") -> None:
        p = Path(fw_dir)
        self.fw_dir = p.parent if p.suffix == ".so" else p
        for f in (self.fw_dir / n for n in ("libpolicy.so", "policy_weights.h", "policy_model.json")):
            if not f.is_file():
                raise BindingError(f"{f}: missing (run `make export DTYPE=<dtype>` to build {self.fw_dir}/)")
        # the set is read where it is now (out_dir is a symlink an export switches): one folder, checked
        real = self.fw_dir.resolve()
        try:
            verify_set(real, need=("policy_weights.h", "policy_model.json", "libpolicy.so"))
        except ManifestError as e:
            raise BindingError(f"{self.fw_dir}: {e}") from None
        self.so_path = real / "libpolicy.so"
        hdr, js = real / "policy_weights.h", real / "policy_model.json"
        if on_sanitized not in ("ignore", "warn", "raise"):
            raise ValueError(f"on_sanitized={on_sanitized!r}; use 'ignore', 'warn' or 'raise'")
        self.on_sanitized = on_sanitized
        self.header = parse_header(hdr)
        self.qm = json.loads(js.read_text())
        self._read_constants()
        self.lib = C.CDLL(str(self.so_path.resolve()))
        self._declare()
        self.last_status = POLICY_OK
        if probe:
            self.probe()

    # --- constants ------------------------------------------------------------------------
    def _read_constants(self) -> None:
        h, q = self.header, self.qm
        need = ("POLICY_CONTRACT_VERSION", "POLICY_DTYPE_NAME", "POLICY_N_INPUTS", "POLICY_N_OUTPUTS",
                "POLICY_MODEL_SHA256", "POLICY_ROUNDING_NAME", "POLICY_N_LAYERS")
        miss = [k for k in need if k not in h]
        if miss:
            raise BindingError(f"{self.fw_dir}/policy_weights.h lacks {', '.join(miss)}: regenerate it with `make export`")
        self.contract_version = int(h["POLICY_CONTRACT_VERSION"])
        self.dtype = str(h["POLICY_DTYPE_NAME"])
        self.n_inputs = int(h["POLICY_N_INPUTS"])
        self.n_outputs = int(h["POLICY_N_OUTPUTS"])
        self.n_layers = int(h["POLICY_N_LAYERS"])
        self.model_sha256 = str(h["POLICY_MODEL_SHA256"])
        self.rounding = str(h["POLICY_ROUNDING_NAME"])
        self.kind = "generic" if int(h.get("POLICY_KIND_GENERIC", 0)) else "nav"
        if self.kind == "nav" and "POLICY_D_MAX_PX" not in h:
            raise BindingError(f"{self.fw_dir}/policy_weights.h lacks POLICY_D_MAX_PX: regenerate it with `make export`")
        self.d_max_px = int(h.get("POLICY_D_MAX_PX", 0))
        self.out_scale = float(h.get("POLICY_OUT_SCALE", 1.0))
        # headers before sensor layouts leave them to policy.h's defaults (18, 0)
        self.n_sensors = int(h.get("POLICY_N_SENSORS", N_SENSORS))
        self.n_prev = int(h.get("POLICY_N_PREV", 0))
        if (q.get("kind") == "generic") != (self.kind == "generic"):
            raise BindingError(f"{self.fw_dir}: policy_weights.h (POLICY_KIND_GENERIC {int(self.kind == 'generic')}) and "
                               f"policy_model.json (kind {q.get('kind', 'nav')!r}) disagree: rerun `make export`")
        self.spec = emu.spec_of(q)  # the contract's input domain (export.emulator.InputSpec)
        self.layout = self.spec.layout  # nav: the sensor layout; generic: None
        want = self.n_inputs if self.kind == "generic" else self.spec.n_sensors
        if self.n_sensors != want or self.n_inputs != self.n_sensors + N_ACTIONS * self.n_prev:
            raise BindingError(f"{self.fw_dir}/policy_weights.h: POLICY_N_INPUTS {self.n_inputs}, POLICY_N_SENSORS "
                               f"{self.n_sensors}, POLICY_N_PREV {self.n_prev}: expected {want} sensors + 3 x n_prev "
                               f"inputs ({self.kind} contract of policy_model.json)")
        if self.contract_version != CONTRACT_VERSION:
            raise BindingError(f"{self.fw_dir}: contract version {self.contract_version}, this binding implements "
                               f"{CONTRACT_VERSION}: regenerate with `make export` or update host_sim/binding.py")
        if self.dtype not in DTYPES:
            raise BindingError(f"{self.fw_dir}: dtype {self.dtype!r} is not one of {', '.join(DTYPES)}")
        pairs = {"contract_version": self.contract_version, "dtype": self.dtype, "n_in": self.n_inputs,
                 "n_out": self.n_outputs, "onnx_sha256": self.model_sha256, "rounding": self.rounding,
                 "d_max_px": self.d_max_px}
        if self.kind == "nav" and "POLICY_N_BEAMS" in h and int(h["POLICY_N_BEAMS"]) != self.spec.nb:
            pairs["n_beams"] = int(h["POLICY_N_BEAMS"])  # reported below: the json's layout has another count
        bad = [f"{k}: header {v!r} vs json {q.get(k)!r}" for k, v in pairs.items() if q.get(k) != v]
        if int(q.get("n_prev", 0)) != self.n_prev:
            bad.append(f"n_prev: header {self.n_prev} vs json {q.get('n_prev', 0)}")
        if len(q.get("layers", ())) != self.n_layers:
            bad.append(f"layers: header {self.n_layers} vs json {len(q.get('layers', ()))}")
        if bad:
            raise BindingError(f"{self.fw_dir}: policy_weights.h and policy_model.json disagree ({'; '.join(bad)}): "
                               "they come from different exports; rerun `make export`")
        self.is_float = self.dtype == "float32"
        self._out_ct = C.c_float if self.is_float else C.c_int32
        self._out_np = np.float32 if self.is_float else np.int32

    @property
    def labels(self) -> tuple[str, ...]:
        """ahead, left, right for 3 outputs; out0..out<n-1> for another count (1..255)."""
        return ACTION_LABELS[: self.n_outputs] if self.n_outputs == 3 else tuple(f"out{i}" for i in range(self.n_outputs))

    def _check_shield(self, shield) -> None:
        if shield is not None and self.n_outputs != 3:
            raise BindingError(f"{self.fw_dir}: the ahead shield needs a build of 3 outputs (ahead, left, right); "
                               f"this one has {self.n_outputs}")

    def describe(self) -> dict:
        return {"fw_dir": str(self.fw_dir), "dtype": self.dtype, "rounding": self.rounding,
                "contract_version": self.contract_version, "n_inputs": self.n_inputs, "n_outputs": self.n_outputs,
                "n_layers": self.n_layers, "model_sha256": self.model_sha256, "d_max_px": self.d_max_px,
                "n_sensors": self.n_sensors, "n_prev": self.n_prev, "kind": self.kind,
                "sensor_layout": self.layout.as_dict() if self.layout is not None else None,
                "so_sha256": sha256_file(self.so_path)}

    # --- prototypes -----------------------------------------------------------------------
    def _declare(self) -> None:
        L, st, sz = self.lib, C.c_int, C.c_size_t
        outp = C.POINTER(self._out_ct)
        protos = {  # name: (argtypes, restype), exactly as firmware_c/policy.h
            "policy_status_str": ([C.c_int], C.c_char_p),
            "policy_decide_raw": ([_I16P, _U8P], st),
            "policy_forward_raw": ([_I16P, _U8P, outp], st),
            "policy_forward_raw_batch": ([_I16P, sz, _U8P, outp], st),
            "policy_decide_raw_batch": ([_I16P, sz, _U8P], st),
            "policy_sample_raw": ([_I16P, _U32P, _U8P, _U32P], st),
            "policy_raw_from_f32": ([_F32P, _I16P], st),
            "policy_decide_f32": ([_F32P, _U8P], st),
            "policy_forward_f32": ([_F32P, _U8P, outp], st),
            "policy_forward_f32_batch": ([_F32P, sz, _U8P, outp], st),
            "policy_decide_f32_batch": ([_F32P, sz, _U8P], st),
            "policy_sample_f32": ([_F32P, _U32P, _U8P, _U32P], st),
        }
        nav = self.kind == "nav"  # a generic build has no memory / step / shield API (firmware_c/policy.h)
        if nav:
            protos.update({
                "policy_memory_reset": ([_U8P], None),  # policy_memory_t *: uint8_t prev[max(n_prev, 1)]
                "policy_step_raw": ([_U8P, _I16P, _U8P], st),
                "policy_step_raw_batch": ([_U8P, _I16P, sz, _U8P], st),
                "policy_step_f32": ([_U8P, _F32P, _U8P], st),
                "policy_step_f32_batch": ([_U8P, _F32P, sz, _U8P], st),
            })
        three = {  # the shielded steps: only in builds of 3 outputs (ahead, left, right; firmware_c/policy.h)
            "policy_step_shielded_f32_batch": ([_U8P, C.POINTER(Shield), _F32P, sz, _U8P], st),
            "policy_step_shielded_raw": ([_U8P, C.POINTER(Shield), _I16P, _U8P], st),
        }
        if self.n_outputs == 3 and nav:
            protos.update(three)
        newer = {  # the stochastic step: libraries built before it still load; its methods then say to rebuild
            "policy_step_sample_raw": ([_U8P, C.POINTER(Shield), _I16P, _U32P, _U8P, _U32P], st),
            "policy_step_sample_f32": ([_U8P, C.POINTER(Shield), _F32P, _U32P, _U8P, _U32P], st),
            "policy_step_sample_f32_batch": ([_U8P, C.POINTER(Shield), _F32P, sz, _U32P, _U8P, _U32P], st),
        }
        self._missing = [name for name in newer if not hasattr(L, name)] if (self.n_outputs == 3 and nav) \
            else list(newer)
        escape = {  # the escape step (firmware_c/policy_escape.h): newer still
            "policy_step_escape_raw": ([_U8P, C.POINTER(Shield), C.POINTER(EscapeParams), C.c_void_p, _I16P, _U8P], st),
            "policy_step_escape_f32_batch": ([_U8P, C.POINTER(Shield), C.POINTER(EscapeParams), C.c_void_p, _F32P, sz,
                                              _U8P], st),
        }
        self._missing_escape = [name for name in escape if not hasattr(L, name)] if (self.n_outputs == 3 and nav) \
            else list(escape)
        newer.update({k: v for k, v in escape.items() if k not in self._missing_escape})
        for name, (args, res) in {**protos, **{k: v for k, v in newer.items() if k not in self._missing}}.items():
            try:
                fn = getattr(L, name)
            except AttributeError:
                raise BindingError(f"{self.so_path}: symbol {name} missing (built with POLICY_NO_FLOAT_API or "
                                   "from other sources?): rebuild with `make export`") from None
            fn.argtypes, fn.restype = args, res
        # Hot-path prototypes of the same symbols taking addresses (c_void_p): no ctypes pointer objects
        # are built per call. The typed prototypes above stay on self.lib for direct use.
        V = C.c_void_p
        self._sample_raw_v = C.CFUNCTYPE(C.c_int, V, V, V, V)(("policy_sample_raw", L))
        self._sample_f32_v = C.CFUNCTYPE(C.c_int, V, V, V, V)(("policy_sample_f32", L))
        self._raw_from_f32_v = C.CFUNCTYPE(C.c_int, V, V)(("policy_raw_from_f32", L))
        Z = C.c_size_t
        self._fwd_raw_v = C.CFUNCTYPE(C.c_int, V, Z, V, V)(("policy_forward_raw_batch", L))
        self._dec_raw_v = C.CFUNCTYPE(C.c_int, V, Z, V)(("policy_decide_raw_batch", L))
        self._fwd_f32_v = C.CFUNCTYPE(C.c_int, V, Z, V, V)(("policy_forward_f32_batch", L))
        self._dec_f32_v = C.CFUNCTYPE(C.c_int, V, Z, V)(("policy_decide_f32_batch", L))
        self._fwd_raw1_v = C.CFUNCTYPE(C.c_int, V, V, V)(("policy_forward_raw", L))
        if nav:
            self._step_raw_v = C.CFUNCTYPE(C.c_int, V, V, Z, V)(("policy_step_raw_batch", L))
            self._step_f32_v = C.CFUNCTYPE(C.c_int, V, V, Z, V)(("policy_step_f32_batch", L))
            self._step_raw1_v = C.CFUNCTYPE(C.c_int, V, V, V)(("policy_step_raw", L))
        if self.n_outputs == 3 and nav:
            self._step_sh_f32_v = C.CFUNCTYPE(C.c_int, V, V, V, Z, V)(("policy_step_shielded_f32_batch", L))
            self._step_sh_raw1_v = C.CFUNCTYPE(C.c_int, V, V, V, V)(("policy_step_shielded_raw", L))
        if not self._missing:
            self._step_smp_raw_v = C.CFUNCTYPE(C.c_int, V, V, V, V, V, V)(("policy_step_sample_raw", L))
            self._step_smp_f32_v = C.CFUNCTYPE(C.c_int, V, V, V, Z, V, V, V)(("policy_step_sample_f32_batch", L))
        if not self._missing_escape:
            self._step_esc_raw_v = C.CFUNCTYPE(C.c_int, V, V, V, V, V, V)(("policy_step_escape_raw", L))
            self._step_esc_f32_v = C.CFUNCTYPE(C.c_int, V, V, V, V, V, Z, V)(("policy_step_escape_f32_batch", L))
        names = [L.policy_status_str(i).decode() for i in range(len(STATUS_NAMES) + 1)]
        if tuple(names[:-1]) != STATUS_NAMES or names[-1] != "POLICY_STATUS_UNKNOWN":
            raise BindingError(f"{self.so_path}: policy_status_str gives {names}, this binding expects "
                               f"{list(STATUS_NAMES)} + POLICY_STATUS_UNKNOWN: update host_sim/binding.py")

    def status_str(self, status: int) -> str:
        return self.lib.policy_status_str(int(status)).decode()

    def _check(self, fn: str, status: int) -> int:
        if status not in (POLICY_OK, POLICY_OK_SANITIZED):
            raise PolicyStatusError(fn, status, self.status_str(status))
        self.last_status = status
        if status == POLICY_OK_SANITIZED and self.on_sanitized != "ignore":
            msg = f"{fn}: POLICY_OK_SANITIZED: some input was outside its domain and was clamped/wrapped"
            if self.on_sanitized == "raise":
                raise ValueError(msg)
            warnings.warn(msg, PolicySanitizedWarning, stacklevel=3)
        return status

    # --- argument conversion --------------------------------------------------------------
    def _rows(self, x: np.ndarray, what: str) -> np.ndarray:
        x = np.asarray(x)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ValueError(f"{what}: shape {x.shape}, expected (B, {self.n_inputs}) or ({self.n_inputs},)")
        return x

    def _raw_arg(self, raw) -> np.ndarray:
        return self._raw_arg_w(raw, self.n_inputs)

    def _raw_arg_w(self, raw, width: int) -> np.ndarray:
        raw = self._rows(raw, "raw obs") if width == self.n_inputs else self._sensors(raw, "raw sensors")
        if raw.dtype != np.int16:
            if not np.issubdtype(raw.dtype, np.integer):
                r = np.asarray(raw, dtype=np.float64)
                if not np.all(np.isfinite(r)) or np.any(r != np.round(r)):
                    i = np.argwhere(~np.isfinite(r) | (r != np.round(r)))[0]
                    raise ValueError(f"raw obs[{i[0]}, {i[1]}] = {r[tuple(i)]!r}: the raw entry takes integers "
                                     "(px, centidegrees); use the *_f32 entries for px / degrees")
            r = raw.astype(np.int64)
            out = (r < -32768) | (r > 32767)
            if out.any():
                i = np.argwhere(out)[0]
                raise ValueError(f"raw obs[{i[0]}, {i[1]}] = {r[tuple(i)]}: outside int16 [-32768, 32767], "
                                 "the raw entry's type (valid domain: ranges [0, d_max] px, phi (-18000, 18000] cdeg)")
            raw = r.astype(np.int16)
        return np.ascontiguousarray(raw)

    def _f32_arg(self, obs) -> np.ndarray:
        return np.ascontiguousarray(self._rows(obs, "obs"), dtype=np.float32)

    # --- deterministic entries (batched) ---------------------------------------------------
    def forward_raw(self, raw) -> tuple[np.ndarray, np.ndarray]:
        """raw (B, 18) int16 (px, centidegrees) -> actions (B,) int64, outputs (B, n_out) int32 / float32."""
        r = self._raw_arg(raw)
        n = r.shape[0]
        act = np.empty(n, np.uint8)
        out = np.empty((n, self.n_outputs), self._out_np)
        s = self._fwd_raw_v(r.ctypes.data, n, act.ctypes.data, out.ctypes.data)
        self._check("policy_forward_raw_batch", s)
        return act.astype(np.int64), out

    def forward_raw_rows(self, raw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As forward_raw, one policy_forward_raw call per row, with each row's status:
        -> actions (B,), outputs (B, n_out), statuses (B,) int64 (0 OK, 1 sanitized)."""
        r = self._raw_arg(raw)
        n = r.shape[0]
        act = np.empty(n, np.uint8)
        out = np.empty((n, self.n_outputs), self._out_np)
        sts = np.empty(n, np.int64)
        fn, ra, rs, aa, oa, os_ = self._fwd_raw1_v, r.ctypes.data, r.strides[0], act.ctypes.data, out.ctypes.data, \
            out.strides[0]
        for i in range(n):
            s = fn(ra + i * rs, aa + i, oa + i * os_)
            if s > POLICY_OK_SANITIZED:
                raise PolicyStatusError("policy_forward_raw", s, self.status_str(s))
            sts[i] = s
        self._check("policy_forward_raw", int(sts.max()) if n else POLICY_OK)
        return act.astype(np.int64), out, sts

    def decide_raw(self, raw) -> np.ndarray:
        """raw (B, 18) int16 -> actions (B,) int64 (policy_decide_raw_batch)."""
        r = self._raw_arg(raw)
        act = np.empty(r.shape[0], np.uint8)
        s = self._dec_raw_v(r.ctypes.data, r.shape[0], act.ctypes.data)
        self._check("policy_decide_raw_batch", s)
        return act.astype(np.int64)

    def forward_f32(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """obs (B, 18) px / degrees (cast to float32; sanitized by the C) -> actions (B,), outputs (B, n_out)."""
        x = self._f32_arg(obs)
        n = x.shape[0]
        act = np.empty(n, np.uint8)
        out = np.empty((n, self.n_outputs), self._out_np)
        s = self._fwd_f32_v(x.ctypes.data, n, act.ctypes.data, out.ctypes.data)
        self._check("policy_forward_f32_batch", s)
        return act.astype(np.int64), out

    def decide_f32(self, obs) -> np.ndarray:
        """obs (B, 18) px / degrees -> actions (B,) int64 (policy_decide_f32_batch)."""
        x = self._f32_arg(obs)
        act = np.empty(x.shape[0], np.uint8)
        s = self._dec_f32_v(x.ctypes.data, x.shape[0], act.ctypes.data)
        self._check("policy_decide_f32_batch", s)
        return act.astype(np.int64)

    def raw_from_f32(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """The float entry's sanitizer + rounding: obs (B, 18) -> raw (B, 18) int16, sanitized (B,) bool."""
        x = self._f32_arg(obs)
        n = x.shape[0]
        raw = np.empty((n, self.n_inputs), np.int16)
        bad = np.empty(n, bool)
        fn, xs, rs = self._raw_from_f32_v, x.strides[0], raw.strides[0]
        xa, ra = x.ctypes.data, raw.ctypes.data
        worst = POLICY_OK
        for i in range(n):
            s = fn(xa + i * xs, ra + i * rs)
            if s > POLICY_OK_SANITIZED:
                raise PolicyStatusError("policy_raw_from_f32", s, self.status_str(s))
            bad[i] = s == POLICY_OK_SANITIZED
            worst = max(worst, s)
        self._check("policy_raw_from_f32", worst)
        return raw, bad

    # --- step API (sensors + caller-held memory) -------------------------------------------
    def _need_nav(self, what: str) -> None:
        if self.kind != "nav":
            raise BindingError(f"{self.fw_dir}: {what} is the nav contract's; this is a generic build "
                               "(POLICY_KIND_GENERIC: no memory, step, shield or scan API)")

    def memory(self, n: int = 1) -> PolicyMemory:
        """n fresh memories (policy_memory_reset on each, so the C defines "none")."""
        self._need_nav("the step API's memory")
        mem = PolicyMemory(n, self.n_prev)
        for i in range(len(mem)):
            self.lib.policy_memory_reset(mem.prev[i].ctypes.data_as(_U8P))
        return mem

    def reset_memory(self, mem: PolicyMemory, rows) -> None:
        """policy_memory_reset on the given robots of mem (indices or a bool mask): an episode starts."""
        idx = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows, dtype=np.int64).reshape(-1)
        for i in idx:
            self.lib.policy_memory_reset(mem.prev[int(i)].ctypes.data_as(_U8P))

    def _sensors(self, x: np.ndarray, what: str) -> np.ndarray:
        x = np.asarray(x)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.n_sensors:
            raise ValueError(f"{what}: shape {x.shape}, the step API takes the {self.n_sensors} sensors (B, "
                             f"{self.n_sensors}) (the memory adds the {3 * self.n_prev} one-hot inputs)")
        return x

    def _mem_arg(self, mem: PolicyMemory, n: int) -> PolicyMemory:
        self._need_nav("the step API")
        if not isinstance(mem, PolicyMemory):
            raise TypeError(f"mem must be a host_sim.binding.PolicyMemory (Policy.memory(n)), not {type(mem).__name__}")
        if mem.n_prev != self.n_prev or len(mem) != n or not mem.prev.flags.c_contiguous:
            raise ValueError(f"{mem!r} for {n} sensor rows of a build with n_prev {self.n_prev}: use Policy.memory({n})")
        return mem

    def step_f32_batch(self, mem: PolicyMemory, obs_sensors, shield: "Shield | None" = None) -> np.ndarray:
        """Robot i decides on obs_sensors[i] (18: px / degrees, float32) + mem's one-hots (policy_step_f32_batch);
        with a Shield, the ahead shield sits between the network and the memory (policy_step_shielded_f32_batch;
        spec world.shield). mem is shifted in place. -> executed actions (B,) int64."""
        self._check_shield(shield)
        x = np.ascontiguousarray(self._sensors(obs_sensors, "obs_sensors"), dtype=np.float32)
        m = self._mem_arg(mem, x.shape[0])
        act = np.empty(x.shape[0], np.uint8)
        if shield is None:
            name = "policy_step_f32_batch"
            s = self._step_f32_v(m.prev.ctypes.data, x.ctypes.data, x.shape[0], act.ctypes.data)
        else:
            name = "policy_step_shielded_f32_batch"
            s = self._step_sh_f32_v(m.prev.ctypes.data, C.addressof(shield), x.ctypes.data, x.shape[0],
                                    act.ctypes.data)
        self._check(name, s)
        return act.astype(np.int64)

    def step_raw_batch(self, mem: PolicyMemory, raw_sensors) -> np.ndarray:
        """As step_f32_batch on raw sensors (B, 18) int16 (px, centidegrees) (policy_step_raw_batch)."""
        r = self._raw_arg_w(raw_sensors, self.n_sensors)
        m = self._mem_arg(mem, r.shape[0])
        act = np.empty(r.shape[0], np.uint8)
        s = self._step_raw_v(m.prev.ctypes.data, r.ctypes.data, r.shape[0], act.ctypes.data)
        self._check("policy_step_raw_batch", s)
        return act.astype(np.int64)

    def step_raw(self, mem: PolicyMemory, raw_sensors, shield: "Shield | None" = None,
                 statuses: bool = False):
        """The firmware's single-robot step entries, one C call per row: policy_step_raw, or with a Shield
        policy_step_shielded_raw (network, then the ahead shield on sensors[0..16] as given, then the
        memory push of the executed action). Row i steps robot mem[i]. -> actions (B,) int64
        [, statuses (B,) int64 if statuses]."""
        self._check_shield(shield)
        r = self._raw_arg_w(raw_sensors, self.n_sensors)
        n = r.shape[0]
        m = self._mem_arg(mem, n)
        act = np.empty(n, np.uint8)
        sts = np.empty(n, np.int64)
        ma, ms, ra, rs, aa = m.prev.ctypes.data, m.prev.strides[0], r.ctypes.data, r.strides[0], act.ctypes.data
        if shield is None:
            name, fn = "policy_step_raw", self._step_raw1_v
            for i in range(n):
                sts[i] = fn(ma + i * ms, ra + i * rs, aa + i)
        else:
            name, fn, sh = "policy_step_shielded_raw", self._step_sh_raw1_v, C.addressof(shield)
            for i in range(n):
                sts[i] = fn(ma + i * ms, sh, ra + i * rs, aa + i)
        bad = np.flatnonzero(sts > POLICY_OK_SANITIZED)
        if len(bad):
            s = int(sts[bad[0]])
            raise PolicyStatusError(name, s, self.status_str(s))
        self._check(name, int(sts.max()) if n else POLICY_OK)
        return (act.astype(np.int64), sts) if statuses else act.astype(np.int64)

    # --- stochastic step (sensors + memory + one PRNG state per robot) -----------------------
    def check_step_sample(self) -> None:
        """BindingError unless the library has the stochastic step (libraries built before it lack it)."""
        if self.n_outputs != 3:
            raise BindingError(f"{self.fw_dir}: a build of {self.n_outputs} outputs has no shielded or stochastic "
                               "step (they need the 3 actions ahead, left, right; firmware_c/policy.h)")
        if self._missing:
            raise BindingError(f"{self.so_path} predates the stochastic step ({', '.join(self._missing)} missing): "
                               "rebuild it with `make export`")

    def _states_arg(self, rng_states, n: int) -> np.ndarray:
        self.check_step_sample()
        if not isinstance(rng_states, np.ndarray) or rng_states.dtype != np.uint32:
            raise TypeError("rng_states must be a numpy uint32 array (B,) (advanced in place; host_sim.binding."
                            f"prng_states makes one), not {type(rng_states).__name__} "
                            f"{getattr(rng_states, 'dtype', '')}".rstrip())
        if rng_states.shape != (n,) or not rng_states.flags.c_contiguous or not rng_states.flags.writeable:
            raise ValueError(f"rng_states: shape {rng_states.shape}, expected a writeable C-contiguous ({n},): one "
                             "xorshift32 state per sensor row")
        return rng_states

    def step_sample_f32_batch(self, mem: PolicyMemory, obs_sensors, rng_states: np.ndarray,
                              shield: "Shield | None" = None, probs: bool = False):
        """As step_f32_batch, the action drawn from the softmax as policy_sample_f32 draws it on the full input
        (policy_step_sample_f32_batch): robot i uses rng_states[i] (uint32, nonzero; one xorshift32 step, in
        place); with a Shield, a drawn blocked ahead becomes the network's preferred turn. mem is shifted
        by the executed actions. -> actions (B,) int64 [, probs_q16 (B, n_out) int64 if probs]."""
        x = np.ascontiguousarray(self._sensors(obs_sensors, "obs_sensors"), dtype=np.float32)
        n = x.shape[0]
        m, st = self._mem_arg(mem, n), self._states_arg(rng_states, n)
        act = np.empty(n, np.uint8)
        pq = np.empty((n, self.n_outputs), np.uint32)
        s = self._step_smp_f32_v(m.prev.ctypes.data, None if shield is None else C.addressof(shield), x.ctypes.data,
                                 n, st.ctypes.data, act.ctypes.data, pq.ctypes.data)
        self._check("policy_step_sample_f32_batch", s)
        return (act.astype(np.int64), pq.astype(np.int64)) if probs else act.astype(np.int64)

    def step_sample_raw(self, mem: PolicyMemory, raw_sensors, rng_states: np.ndarray,
                        shield: "Shield | None" = None, probs: bool = False):
        """As step_sample_f32_batch on raw sensors (B, 18) int16 (px, centidegrees): policy_step_sample_raw,
        one C call per robot (the library has no raw batch form of it)."""
        r = self._raw_arg_w(raw_sensors, self.n_sensors)
        n = r.shape[0]
        m, st = self._mem_arg(mem, n), self._states_arg(rng_states, n)
        act = np.empty(n, np.uint8)
        pq = np.empty((n, self.n_outputs), np.uint32)
        fn, sh = self._step_smp_raw_v, None if shield is None else C.addressof(shield)
        ma, ms, ra, rs = m.prev.ctypes.data, m.prev.strides[0], r.ctypes.data, r.strides[0]
        sa, aa, pa, ps = st.ctypes.data, act.ctypes.data, pq.ctypes.data, pq.strides[0]
        if n and not st.all():  # as the batch entries: a zero state anywhere -> nothing computed, nothing changed
            raise PolicyStatusError("policy_step_sample_raw", POLICY_ERR_RNG_STATE, self.status_str(POLICY_ERR_RNG_STATE))
        worst = POLICY_OK
        for i in range(n):
            s = fn(ma + i * ms, sh, ra + i * rs, sa + 4 * i, aa + i, pa + i * ps)
            if s > POLICY_OK_SANITIZED:
                raise PolicyStatusError("policy_step_sample_raw", s, self.status_str(s))
            worst = max(worst, s)
        self._check("policy_step_sample_raw", worst)
        return (act.astype(np.int64), pq.astype(np.int64)) if probs else act.astype(np.int64)

    # --- escape step (sensors + memory + one policy_escape_state_t per robot) ------------------
    def check_step_escape(self) -> None:
        """BindingError unless the library has the escape step (policy_step_escape_*)."""
        self.check_step_sample()
        if self._missing_escape:
            raise BindingError(f"{self.so_path} predates the escape step ({', '.join(self._missing_escape)} missing): "
                               "rebuild it with `make export`")

    def _escape_args(self, states, escape, n: int) -> tuple[np.ndarray, "EscapeParams"]:
        self.check_step_escape()
        if not isinstance(states, np.ndarray) or states.dtype != ESCAPE_STATE:
            raise TypeError("states must be a numpy ESCAPE_STATE array (B,) (advanced in place; host_sim.binding."
                            f"escape_states makes one), not {type(states).__name__} {getattr(states, 'dtype', '')}".rstrip())
        if states.shape != (n,) or not states.flags.c_contiguous or not states.flags.writeable:
            raise ValueError(f"states: shape {states.shape}, expected a writeable C-contiguous ({n},): one "
                             "policy_escape_state_t per sensor row")
        if not isinstance(escape, EscapeParams):
            raise TypeError(f"escape must be a host_sim.binding.EscapeParams, not {type(escape).__name__}")
        if n and not states["rng"].all():  # as the batch entry: a zero state anywhere -> nothing computed
            raise PolicyStatusError("policy_step_escape", POLICY_ERR_RNG_STATE, self.status_str(POLICY_ERR_RNG_STATE))
        return states, escape

    def step_escape_f32_batch(self, mem: PolicyMemory, obs_sensors, states: np.ndarray, escape: "EscapeParams",
                              shield: "Shield | None" = None) -> np.ndarray:
        """The escape step (policy_step_escape_f32_batch; world/escape.py): robot i decides as
        step_f32_batch (with a Shield: shielded) unless states[i] is in a window of draws, where it draws as
        step_sample_f32_batch with states[i]["rng"]; states and mem advance in place. -> actions (B,) int64."""
        x = np.ascontiguousarray(self._sensors(obs_sensors, "obs_sensors"), dtype=np.float32)
        n = x.shape[0]
        m = self._mem_arg(mem, n)
        st, esc = self._escape_args(states, escape, n)
        act = np.empty(n, np.uint8)
        s = self._step_esc_f32_v(m.prev.ctypes.data, None if shield is None else C.addressof(shield),
                                 C.addressof(esc), st.ctypes.data, x.ctypes.data, n, act.ctypes.data)
        self._check("policy_step_escape_f32_batch", s)
        return act.astype(np.int64)

    def step_escape_raw(self, mem: PolicyMemory, raw_sensors, states: np.ndarray, escape: "EscapeParams",
                        shield: "Shield | None" = None, statuses: bool = False):
        """As step_escape_f32_batch on raw sensors (B, 18) int16: policy_step_escape_raw, one C call per robot
        (the entry firmware calls). -> actions (B,) int64 [, statuses (B,) int64 if statuses]."""
        r = self._raw_arg_w(raw_sensors, self.n_sensors)
        n = r.shape[0]
        m = self._mem_arg(mem, n)
        st, esc = self._escape_args(states, escape, n)
        act = np.empty(n, np.uint8)
        fn, sh, ea = self._step_esc_raw_v, None if shield is None else C.addressof(shield), C.addressof(esc)
        ma, ms, ra, rs, sa, aa = m.prev.ctypes.data, m.prev.strides[0], r.ctypes.data, r.strides[0], st.ctypes.data, \
            act.ctypes.data
        sts = np.empty(n, np.int64)
        for i in range(n):
            s = fn(ma + i * ms, sh, ea, sa + ESCAPE_STATE.itemsize * i, ra + i * rs, aa + i)
            if s > POLICY_OK_SANITIZED:
                raise PolicyStatusError("policy_step_escape_raw", s, self.status_str(s))
            sts[i] = s
        self._check("policy_step_escape_raw", int(sts.max()) if n else POLICY_OK)
        return (act.astype(np.int64), sts) if statuses else act.astype(np.int64)

    def memory_inputs(self, mem: PolicyMemory) -> np.ndarray:
        """The one-hot inputs (B, 3 n_prev) float32 the step entries add for mem (export.emulator.memory_onehot)."""
        return emu.memory_onehot(mem.prev, self.n_prev)[0].astype(np.float32)

    # --- stochastic entries (one C call per row; the state threads through the rows) -------
    def _sample(self, fn, name: str, x: np.ndarray, rng: PRNGState) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(rng, PRNGState):
            raise TypeError(f"rng must be a host_sim.binding.PRNGState, not {type(rng).__name__}")
        n = x.shape[0]
        act = np.empty(n, np.uint8)
        probs = np.empty((n, self.n_outputs), np.uint32)
        xa, xs, aa, pa, ps = x.ctypes.data, x.strides[0], act.ctypes.data, probs.ctypes.data, probs.strides[0]
        sa = C.addressof(rng._c)
        worst = POLICY_OK
        for i in range(n):
            s = fn(xa + i * xs, sa, aa + i, pa + i * ps)
            if s > POLICY_OK_SANITIZED:
                raise PolicyStatusError(name, s, self.status_str(s))
            worst = max(worst, s)
        self._check(name, worst)
        return act.astype(np.int64), probs.astype(np.int64)

    def sample_raw(self, raw, rng: PRNGState) -> tuple[np.ndarray, np.ndarray]:
        """Sampled actions (B,) and Q16 probabilities (B, n_out); row i uses the i-th xorshift32 step of rng."""
        return self._sample(self._sample_raw_v, "policy_sample_raw", self._raw_arg(raw), rng)

    def sample_f32(self, obs, rng: PRNGState) -> tuple[np.ndarray, np.ndarray]:
        """As sample_raw through the float entry (obs px / degrees)."""
        return self._sample(self._sample_f32_v, "policy_sample_f32", self._f32_arg(obs), rng)

    # --- helpers --------------------------------------------------------------------------
    def probs(self, out: np.ndarray) -> np.ndarray:
        """Float64 softmax of the raw outputs (int builds: logits = out * POLICY_OUT_SCALE)."""
        z = np.asarray(out, dtype=np.float64) * (1.0 if self.is_float else self.out_scale)
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def sim_policy(self, entry: str = "f32") -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """A policy for world.sim.rollout / rollout_batch: (poses (B,3), obs (B,18)) -> actions (B,).

        entry "f32" (default): the obs (float64 from observe) are cast to float32 and passed to
        policy_decide_f32_batch, as a robot would pass its readings. entry "raw": rounded to
        px / centidegrees in numpy first (float64 round half away), then policy_decide_raw_batch.
        Short-memory builds: a CMemoryPolicy (stateful: reset(n) before each batch of episodes)
        driving policy_step_f32_batch / policy_step_raw_batch.
        """
        if entry not in ("f32", "raw"):
            raise ValueError(f"entry={entry!r}; use 'f32' or 'raw'")
        self._need_nav("a simulator policy")
        if self.n_prev:
            return CMemoryPolicy(self, entry)

        def act(poses: np.ndarray, obs: np.ndarray | None) -> np.ndarray:
            if obs is None:
                raise ValueError("the C policy needs observations: run the simulator with sense=True")
            if entry == "f32":
                return self.decide_f32(obs)
            return self.decide_raw(raw_from_sim_obs(obs, self.layout))

        act.__name__ = f"c_{self.dtype}_{entry}"
        return act

    def check_model(self, model) -> None:
        """Raise BindingError unless this build was generated from `model`.

        model: an ONNX path (sha256 must equal POLICY_MODEL_SHA256, input/output widths equal), a
        training.model.PolicyNet / anything with .config.n_inputs/.n_outputs (widths), or a
        quantized-model dict (sha256 and widths).
        """
        if isinstance(model, (str, Path)):
            p = Path(model)
            if not p.is_file():
                raise BindingError(f"{p}: no such model file")
            sha = sha256_file(p)
            if sha != self.model_sha256:
                raise BindingError(f"{self.fw_dir} was generated from the model with sha256 {self.model_sha256[:12]}..., "
                                   f"not {p} ({sha[:12]}...): run `make export MODEL={p} DTYPE={self.dtype}`")
            import onnx

            m = onnx.load(str(p), load_external_data=False)
            meta = {q.key: q.value for q in m.metadata_props}
            try:
                k = int(meta.get("n_prev", "0"))
            except ValueError:
                k = -1
            if k != self.n_prev:
                raise BindingError(f"{p}: metadata n_prev {meta.get('n_prev', '(absent: 0)')}, library POLICY_N_PREV "
                                   f"{self.n_prev}: run `make export MODEL={p} DTYPE={self.dtype}`")
            dims_in = [d.dim_value for d in m.graph.input[0].type.tensor_type.shape.dim]
            dims_out = [d.dim_value for d in m.graph.output[0].type.tensor_type.shape.dim]
            if (dims_in[-1:] and dims_in[-1] not in (0, self.n_inputs)) or \
                    (dims_out[-1:] and dims_out[-1] not in (0, self.n_outputs)):
                raise BindingError(f"{p}: shapes in {dims_in} out {dims_out}, library {self.n_inputs} -> {self.n_outputs}")
            return
        if isinstance(model, dict):
            if model.get("onnx_sha256") != self.model_sha256 or model.get("n_in") != self.n_inputs \
                    or model.get("n_out") != self.n_outputs or int(model.get("n_prev", 0)) != self.n_prev:
                raise BindingError(f"quantized model {model.get('onnx_sha256', '?')[:12]} {model.get('n_in')}->"
                                   f"{model.get('n_out')} n_prev {model.get('n_prev', 0)} is not this build "
                                   f"({self.model_sha256[:12]} {self.n_inputs}->{self.n_outputs} n_prev {self.n_prev})")
            return
        cfg = getattr(model, "config", None) or getattr(model, "cfg", None)  # PolicyNet / MemoryPolicyNet
        n_out = getattr(cfg, "n_outputs", 3)
        if cfg is None or (cfg.n_inputs, n_out) != (self.n_inputs, self.n_outputs) \
                or int(getattr(cfg, "n_prev", 0)) != self.n_prev:
            got = None if cfg is None else (cfg.n_inputs, n_out, getattr(cfg, "n_prev", 0))
            raise BindingError(f"model widths/n_prev {got} != library {self.n_inputs} -> {self.n_outputs}, "
                               f"n_prev {self.n_prev}")

    def probe(self) -> None:
        """Validate once: fixed vectors through the C and the emulator of policy_model.json must agree."""
        if self.layout is not None and self.layout.is_paper:
            raw = np.array([[0] * 17 + [0], [self.d_max_px] * 17 + [18000], [250] * 17 + [-17999],
                            list(range(0, 17 * 29, 29)) + [4500], [-5] * 17 + [32767]], dtype=np.int64)
        else:  # the domain's corners, its middle, a ramp and out-of-domain values
            lo, hi = self.spec.raw_bounds(self.n_sensors)
            ramp = lo + (hi - lo) * (np.arange(self.n_sensors) % 7) // 6
            raw = np.stack([lo, hi, (lo + hi) // 2, ramp, np.where(np.arange(self.n_sensors) % 2, -32768, 32767)])
        if self.n_prev:  # memory one-hots: none, each action in turn, one out-of-domain entry
            m = np.zeros((len(raw), 3 * self.n_prev), np.int64)
            for i in range(1, 4):
                m[i, i - 1::3] = 1
            m[4, 0] = 7
            raw = np.concatenate([raw, m], axis=1)
        mode, self.on_sanitized = self.on_sanitized, "ignore"
        try:
            a_c, o_c = self.forward_raw(raw)
        finally:
            self.on_sanitized = mode
        if self.is_float:  # the C's float from raw: sanitized raw / (raw units per float unit), in float32
            per = (1.0 / self.spec.raw_unit(self.n_inputs)).astype(np.float32)
            x = (emu.sanitize_raw(raw, self.spec)[0].astype(np.float32) / per).astype(np.float32)
            x = (x + self.spec.raw_offset(self.n_inputs).astype(np.float32)).astype(np.float32)  # generic: + centre
            _, o_e = emu.forward_f32(self.qm, x)
            ok = np.allclose(o_c, o_e, rtol=1e-4, atol=1e-4)
        else:
            a_e, o_e = emu.forward(self.qm, raw)
            ok = np.array_equal(a_c, a_e) and np.array_equal(o_c.astype(np.int64), o_e)
        self.last_status = POLICY_OK
        if not ok:
            raise BindingError(f"{self.so_path} does not compute the model of {self.fw_dir}/policy_model.json "
                               f"(probe: C {o_c.tolist()} vs emulator {np.asarray(o_e).tolist()}): a stale or foreign "
                               "libpolicy.so? rerun `make export`; then `make test-parity` for the full check")

    # --- diagnostics: the C kernels layer by layer -----------------------------------------
    def run_layers(self, q_in: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """Chain the library's exported kernels (policy_fc_*) on one quantized input q_in (n_in,) int16,
        with the layer parameters of policy_model.json; -> [(f"q_{k}", ints), ..., (f"acc_{L-1}", int32)],
        named like export.emulator.forward(..., dump=True) stages. Integer builds only. A diagnostic:
        the parameter struct is read from firmware_c/policy_kernels.h, which must be the header the
        library was compiled with (it is, for builds made by `make export` from this checkout).
        """
        if self.is_float:
            raise ValueError("run_layers: the float32 build has no integer layers")
        S = qparams_struct()
        s16 = self.dtype == "int16"
        first_w16 = bool(self.header.get("POLICY_FIRST_W16", 0))
        keep: list = []

        def arr(v, t):
            a = np.ascontiguousarray(np.asarray(v), dtype=t)
            keep.append(a)
            return a.ctypes.data_as(C.POINTER(np.ctypeslib.as_ctypes_type(t)))

        cur = np.ascontiguousarray(np.asarray(q_in, dtype=np.int16).reshape(-1))
        stages = []
        layers = self.qm["layers"]
        for k, Ld in enumerate(layers):
            last = k == len(layers) - 1
            w16 = int(Ld.get("w_bits", 8)) == 16
            p = S()
            for name, ftype in S._fields_:
                if name in ("n_in", "n_out", "z_out"):
                    setattr(p, name, int(Ld.get(name, 0)))
                elif name == "w":
                    if not w16:
                        p.w = arr(Ld["w"], np.int8)
                elif name == "w16":
                    if w16:
                        p.w16 = arr(Ld["w"], np.int16)
                elif name == "bias":
                    p.bias = arr(Ld[name], np.int32)
                elif name in ("m_pos", "m_neg"):  # contract v2: stored as int16 m16 = M >> 16
                    if not last:
                        setattr(p, name, arr(np.asarray(Ld[name], dtype=np.int64) >> 16, np.int16))
                elif name in ("e_pos", "e_neg"):
                    if not last:
                        setattr(p, name, arr(Ld[name], np.int8))
                else:
                    raise BindingError(f"run_layers: field {name} of policy_fc_q_params_t is unknown to the binding")
            in16 = cur.dtype == np.int16
            if last:
                name = "policy_fc_acc_w16" if (k == 0 and first_w16) else (
                    "policy_fc_acc_s16" if in16 else "policy_fc_acc_s8")
                out_t = np.int32
            elif k == 0 and first_w16:
                name, out_t = ("policy_fc_w16_s16", np.int16) if s16 else ("policy_fc_w16_s8", np.int8)
            elif in16:
                name, out_t = ("policy_fc_s16", np.int16) if s16 else ("policy_fc_s16_s8", np.int8)
            else:
                name, out_t = "policy_fc_s8", np.int8
            fn = getattr(self.lib, name)
            fn.restype = None
            fn.argtypes = [C.c_void_p, C.c_void_p, C.c_void_p]
            y = np.zeros(int(Ld["n_out"]), out_t)
            fn(C.addressof(p), cur.ctypes.data, y.ctypes.data)
            stages.append((f"acc_{k}" if last else f"q_{k}", y.astype(np.int64)))
            cur = y
        return stages


def raw_from_sim_obs(obs, layout=None) -> np.ndarray:
    """Simulator obs (B, n_sensors [+ one-hots]) float -> raw int16: px, centidegrees (float64 round half
    away). layout: the build's sensor layout (Policy.layout: phi at its phi_index, none without phi);
    None: the paper's (phi at column 17)."""
    o = np.asarray(obs, dtype=np.float64)
    p = N_RANGES if layout is None else layout.phi_index
    unit = np.ones(o.shape[1])
    if p is not None:
        unit[p] = PHI_UNIT
    r = np.sign(o) * np.floor(np.abs(o) * unit + 0.5)
    if p is not None:
        r[:, p] = np.where(r[:, p] <= -emu.PHI_RAW_MAX, r[:, p] + 2 * emu.PHI_RAW_MAX, r[:, p])
    return np.clip(r, -32768, 32767).astype(np.int16)


class Shield(C.Structure):
    """policy_shield_t (firmware_c/policy_shield.h): Shield(step_px=10, radius_px=12, margin_px=2)."""

    _fields_ = [("step_px", C.c_int16), ("radius_px", C.c_int16), ("margin_px", C.c_int16)]

    def __init__(self, step_px: int = 10, radius_px: int = 12, margin_px: int = 2) -> None:
        """Each value an integer in int16 (-32768..32767): ctypes would wrap a larger one silently."""
        vals = {"step_px": step_px, "radius_px": radius_px, "margin_px": margin_px}
        for k, v in vals.items():
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not -32768 <= int(v) <= 32767:
                raise ValueError(f"Shield {k}={v!r}: must be an integer in -32768..32767 (int16_t in policy_shield_t)")
        super().__init__(*(int(v) for v in vals.values()))

    def as_dict(self) -> dict:
        return {"step_px": self.step_px, "radius_px": self.radius_px, "margin_px": self.margin_px}


class EscapeParams(C.Structure):
    """policy_escape_t (firmware_c/policy_escape.h): EscapeParams(after=18, span=30) (world.escape.Escape)."""

    _fields_ = [("after", C.c_uint16), ("span", C.c_uint16)]

    def __init__(self, after: int = 18, span: int = 30) -> None:
        vals = {"after": after, "span": span}
        for k, v in vals.items():
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= int(v) <= 0xFFFF:
                raise ValueError(f"EscapeParams {k}={v!r}: must be an integer in 0..65535 (uint16_t in policy_escape_t)")
        super().__init__(*(int(v) for v in vals.values()))

    def as_dict(self) -> dict:
        return {"after": self.after, "span": self.span}


class CMemoryPolicy:
    """Stateful simulator policy of a C build through the step API (any build; memoryless ones just
    decide): one PolicyMemory per robot of the batch, like training.model.TorchPolicy.

        pol = CMemoryPolicy(Policy("build/firmware/int8"))
        pol.reset(B)                  # before each batch of B episodes (training.dagger.evaluate does)
        a = pol(poses, obs)           # obs (B, 18) float px / degrees -> actions (B,); memories shifted
        a = pol(poses, obs_sub, idx)  # host_sim.evaluate style: only robots idx (the running ones) step

    entry "f32": policy_step_f32_batch on obs cast to float32 (with a Shield:
    policy_step_shielded_f32_batch); "raw": rounded in numpy (raw_from_sim_obs), then
    policy_step_raw_batch (with a Shield: policy_step_shielded_raw, one C call per robot, the entry
    firmware calls). A batch of another size than the last reset resets (as TorchPolicy does).
    """

    def __init__(self, policy: Policy, entry: str = "f32", shield: Shield | None = None) -> None:
        if entry not in ("f32", "raw"):
            raise ValueError(f"entry={entry!r}; use 'f32' or 'raw'")
        self.policy, self.entry, self.shield = policy, entry, shield
        self.k = policy.n_prev
        self.mem = policy.memory(1)
        self.__name__ = f"c_{policy.dtype}_{entry}_step" + ("_shielded" if shield is not None else "")

    def reset(self, n: int = 1, robot=None) -> None:
        """n fresh memories (a list of worlds counts its length, for host_sim.evaluate's reset(worlds, robot))."""
        self.mem = self.policy.memory(len(n) if isinstance(n, (list, tuple)) else max(1, int(n)))

    def __call__(self, poses: np.ndarray, obs: np.ndarray | None, idx: np.ndarray | None = None) -> np.ndarray:
        if obs is None:
            raise ValueError("the C policy needs observations: run the simulator with sense=True")
        obs = np.asarray(obs)
        if idx is None:
            if len(self.mem) != obs.shape[0]:
                self.reset(obs.shape[0])
            mem = self.mem
        else:
            idx = np.asarray(idx, dtype=np.int64)
            mem = PolicyMemory(len(idx), self.k)
            mem.prev[:] = self.mem.prev[idx]
        a = self._step(mem, obs, idx)
        if idx is not None:
            self.mem.prev[idx] = mem.prev
        return a

    def _step(self, mem: PolicyMemory, obs: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        if self.entry == "f32":
            return self.policy.step_f32_batch(mem, obs, self.shield)
        raw = raw_from_sim_obs(obs, self.policy.layout)
        if self.shield is not None:
            return self.policy.step_raw(mem, raw, self.shield)
        return self.policy.step_raw_batch(mem, raw)


class CSampledPolicy(CMemoryPolicy):
    """CMemoryPolicy drawing its actions (policy_step_sample_f32_batch; float entry): one xorshift32 state
    per robot slot, set at every reset to prng_seed(seed, slot), or to the given seeds (host_sim.evaluate
    passes the episode indices' seeds), then advanced one step per decision of that slot.

        pol = CSampledPolicy(Policy("build/firmware/int8"), shield=Shield(10, 12, 4), seed=0)
        pol.reset(B)                  # fresh memories and states prng_seed(0, 0..B-1)
        a = pol(poses, obs[, idx])    # as CMemoryPolicy

    Memoryless builds too (their memory only records the last action).
    """

    def __init__(self, policy: Policy, shield: Shield | None = None, seed: int = 0) -> None:
        policy.check_step_sample()
        super().__init__(policy, "f32", shield)
        self.seed = int(seed)
        self.states = prng_states(self.seed, range(1))
        self.__name__ += "_sampled"

    def reset(self, n: int = 1, robot=None, seeds=None) -> None:
        """As CMemoryPolicy.reset, and the states: prng_seed(seed, i) for slot i, or seeds (one per slot, nonzero)."""
        super().reset(n, robot)
        if seeds is None:
            self.states = prng_states(self.seed, range(len(self.mem)))
        else:
            self.states = np.array(seeds, dtype=np.uint32).reshape(-1)
            if len(self.states) != len(self.mem):
                raise ValueError(f"reset: {len(self.states)} seeds for {len(self.mem)} robots")

    def _step(self, mem: PolicyMemory, obs: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        st = self.states if idx is None else self.states[idx]  # a copy for a subset: written back
        a = self.policy.step_sample_f32_batch(mem, obs, st, self.shield)
        if idx is not None:
            self.states[idx] = st
        return a


class CEscapePolicy(CMemoryPolicy):
    """CMemoryPolicy through the escape step (policy_step_escape_f32_batch; world/escape.py): argmax, and
    draws from the softmax in a window after a stall; one policy_escape_state_t per robot slot, set at
    every reset to escape_states(seed, slots), or to the given rng seeds.

        pol = CEscapePolicy(Policy("build/firmware/int8"), shield=Shield(10, 12, 4), escape=EscapeParams(18, 30))
        pol.reset(B)
        a = pol(poses, obs[, idx])
    """

    def __init__(self, policy: Policy, shield: Shield | None = None, escape: "EscapeParams | None" = None,
                 seed: int = 0) -> None:
        policy.check_step_escape()
        super().__init__(policy, "f32", shield)
        self.escape = escape if escape is not None else EscapeParams()
        self.seed = int(seed)
        self.states = escape_states(self.seed, range(1))
        self.__name__ += "_escape"

    def reset(self, n: int = 1, robot=None, seeds=None) -> None:
        """As CMemoryPolicy.reset, and the states: escape_states(seed, slots), or rng = seeds (one per slot)."""
        super().reset(n, robot)
        self.states = escape_states(self.seed, range(len(self.mem)))
        if seeds is not None:
            seeds = np.array(seeds, dtype=np.uint32).reshape(-1)
            if len(seeds) != len(self.mem):
                raise ValueError(f"reset: {len(seeds)} seeds for {len(self.mem)} robots")
            self.states["rng"] = seeds

    def _step(self, mem: PolicyMemory, obs: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
        st = self.states if idx is None else self.states[idx]  # a copy for a subset: written back
        a = self.policy.step_escape_f32_batch(mem, obs, st, self.escape, self.shield)
        if idx is not None:
            self.states[idx] = st
        return a


def load_policy(fw_dir: str | Path, model: str | Path | None = None, **kw) -> Policy:
    """Policy(fw_dir), then check_model(model) if given."""
    pol = Policy(fw_dir, **kw)
    if model is not None:
        pol.check_model(model)
    return pol


SIMD_PATHS = ("scalar", "avx2", "avx512bw", "avx512vnni")  # firmware_c/policy_kernels.h POLICY_SIMD_*


def simd_path(policy: "Policy", force: str | None = None) -> str:
    """The host SIMD path the policy's library runs (policy_simd_path: chosen once per process, from the
    environment's POLICY_SIMD, else the best the CPU has), after forcing `force` (one of SIMD_PATHS or
    "auto") if given. "reference" for a library without the dispatch (-DPOLICY_TILE_ROWS=1 builds).
    Raises BindingError naming a path that is unknown or that the CPU or the build lacks. Every path
    gives the same outputs; the choice is per library file (process-wide, all threads)."""
    lib = policy.lib
    if not hasattr(lib, "policy_simd_path"):
        if force not in (None, "auto", "scalar"):
            raise BindingError(f"{policy.so_path}: SIMD path {force!r}: this build has the reference path only")
        return "reference"
    if force is not None:
        if force not in (*SIMD_PATHS, "auto"):
            raise BindingError(f"SIMD path {force!r}: must be one of {', '.join(SIMD_PATHS)} or auto")
        if lib.policy_simd_select(SIMD_PATHS.index(force) if force != "auto" else -1) < 0:
            raise BindingError(f"{policy.so_path}: SIMD path {force!r}: this CPU or this build lacks it")
    return SIMD_PATHS[lib.policy_simd_path()]
