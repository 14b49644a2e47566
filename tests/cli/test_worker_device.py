"""`lfd-study worker --device cuda` trains on CUDA where torch sees a device and otherwise
refuses to start with a clear message (never silently on the CPU)."""

from __future__ import annotations

import torch
from typer.testing import CliRunner

from lfd_study.cli.main import app


def test_worker_device_cuda_runs_or_refuses_clearly(sqlite_url: str, tmp_path: object) -> None:
    result = CliRunner().invoke(
        app,
        ["worker", "--device", "cuda", "--exit-when-idle", "--db", sqlite_url,
         "--policy-dir", str(tmp_path)],
    )  # fmt: skip
    if torch.cuda.is_available():
        assert result.exit_code == 0, result.output
        assert "worker ran 0 job(s)" in result.output
    else:
        assert result.exit_code == 1
        assert "CUDA was asked for but torch" in result.output
        assert "--device cpu" in result.output


def test_worker_refuses_an_unknown_device(sqlite_url: str) -> None:
    result = CliRunner().invoke(app, ["worker", "--device", "tpu", "--db", sqlite_url])
    assert result.exit_code == 1
    assert "--device must be auto, cpu or cuda" in result.output
