"""A small private ctypes loader for build/firmware/<dtype>/libpolicy.so (for export's own checks).

(The official binding for the simulator lives in host_sim/; this one only serves export.check
and the tests.)
"""
from __future__ import annotations

import ctypes as C
import json
from pathlib import Path

import numpy as np

STATUS = ("POLICY_OK", "POLICY_OK_SANITIZED", "POLICY_ERR_NULL", "POLICY_ERR_RNG_STATE")


class PolicyLib:
    def __init__(self, fw_dir: str | Path):
        fw_dir = Path(fw_dir)
        so = fw_dir / "libpolicy.so"
        if not so.is_file():
            raise FileNotFoundError(f"{so}: not built (run `make export DTYPE=...`)")
        self.qm = json.loads((fw_dir / "policy_model.json").read_text())
        self.dtype = self.qm["dtype"]
        self.n_in, self.n_out = self.qm["n_in"], self.qm["n_out"]
        self.n_prev = int(self.qm.get("n_prev", 0))
        self.n_sensors = self.n_in - 3 * self.n_prev
        self.lib = lib = C.CDLL(str(so.resolve()))
        out_t = C.c_float if self.dtype == "float32" else C.c_int32
        self.out_np = np.float32 if self.dtype == "float32" else np.int32
        P = C.c_void_p
        for name, args in {
            "policy_forward_raw_batch": [P, C.c_size_t, P, P],
            "policy_forward_f32_batch": [P, C.c_size_t, P, P],
            "policy_raw_from_f32": [P, P],
            "policy_sample_raw": [P, P, P, P],
            "policy_sample_f32": [P, P, P, P],
            "policy_decide_raw": [P, P],
            "policy_decide_raw_batch": [P, C.c_size_t, P],
            "policy_step_raw_batch": [P, P, C.c_size_t, P],
            "policy_step_f32_batch": [P, P, C.c_size_t, P],
            "policy_memory_reset": [P],
        }.items():
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = args, C.c_int
        lib.policy_status_str.argtypes, lib.policy_status_str.restype = [C.c_int], C.c_char_p
        del out_t

    def status_str(self, s: int) -> str:
        return self.lib.policy_status_str(s).decode()

    def forward_raw(self, raw) -> tuple[np.ndarray, np.ndarray, int]:
        raw = np.ascontiguousarray(raw, dtype=np.int16).reshape(-1, self.n_in)
        n = raw.shape[0]
        act = np.zeros(n, np.uint8)
        out = np.zeros((n, self.n_out), self.out_np)
        st = self.lib.policy_forward_raw_batch(raw.ctypes.data, n, act.ctypes.data, out.ctypes.data)
        return act.astype(np.int64), out, st

    def forward_f32(self, X) -> tuple[np.ndarray, np.ndarray, int]:
        X = np.ascontiguousarray(X, dtype=np.float32).reshape(-1, self.n_in)
        n = X.shape[0]
        act = np.zeros(n, np.uint8)
        out = np.zeros((n, self.n_out), self.out_np)
        st = self.lib.policy_forward_f32_batch(X.ctypes.data, n, act.ctypes.data, out.ctypes.data)
        return act.astype(np.int64), out, st

    def raw_from_f32(self, X) -> tuple[np.ndarray, np.ndarray]:
        X = np.ascontiguousarray(X, dtype=np.float32).reshape(-1, self.n_in)
        raw = np.zeros(X.shape, np.int16)
        bad = np.zeros(X.shape[0], bool)
        for r in range(X.shape[0]):
            bad[r] = self.lib.policy_raw_from_f32(X[r].ctypes.data, raw[r].ctypes.data) == 1
        return raw.astype(np.int64), bad

    def sample_raw(self, raw, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Sequential sampling with one state across rows; returns actions, probs_q16, final state."""
        raw = np.ascontiguousarray(raw, dtype=np.int16).reshape(-1, self.n_in)
        st = (C.c_uint32 * 1)(seed)
        act = np.zeros(raw.shape[0], np.uint8)
        probs = np.zeros((raw.shape[0], self.n_out), np.uint32)
        for r in range(raw.shape[0]):
            s = self.lib.policy_sample_raw(raw[r].ctypes.data, C.addressof(st), act[r:].ctypes.data,
                                           probs[r].ctypes.data)
            if s > 1:
                raise RuntimeError(f"policy_sample_raw row {r}: {self.status_str(s)}")
        return act.astype(np.int64), probs.astype(np.int64), int(st[0])

    def decide_raw(self, raw) -> np.ndarray:
        raw = np.ascontiguousarray(raw, dtype=np.int16).reshape(-1, self.n_in)
        act = np.zeros(raw.shape[0], np.uint8)
        st = self.lib.policy_decide_raw_batch(raw.ctypes.data, raw.shape[0], act.ctypes.data)
        if st > 1:
            raise RuntimeError(f"policy_decide_raw_batch: {self.status_str(st)}")
        return act.astype(np.int64)

    def memory(self, n: int) -> np.ndarray:
        """n policy_memory_t (uint8 rows of max(n_prev, 1)), reset by policy_memory_reset."""
        mem = np.zeros((n, max(self.n_prev, 1)), np.uint8)
        for r in range(n):
            self.lib.policy_memory_reset(mem[r].ctypes.data)
        return mem

    def step(self, mem: np.ndarray, sensors, f32: bool = False) -> tuple[np.ndarray, int]:
        """One policy_step_{raw,f32}_batch over len(mem) robots; mem (n, max(n_prev,1)) uint8 updated in place."""
        assert mem.dtype == np.uint8 and mem.flags.c_contiguous and mem.shape[1] == max(self.n_prev, 1)
        x = np.ascontiguousarray(sensors, dtype=np.float32 if f32 else np.int16).reshape(len(mem), self.n_sensors)
        act = np.zeros(len(mem), np.uint8)
        fn = self.lib.policy_step_f32_batch if f32 else self.lib.policy_step_raw_batch
        st = fn(mem.ctypes.data, x.ctypes.data, len(mem), act.ctypes.data)
        if st > 1:
            raise RuntimeError(f"policy_step_*_batch: {self.status_str(st)}")
        return act.astype(np.int64), st
