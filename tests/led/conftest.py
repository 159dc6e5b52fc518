"""Fixtures of the LED tests: the firmware and its simavr harness, built once per session."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from led_tx._simavr import SimulatedUno, build_firmware


@pytest.fixture(scope="session")
def firmware() -> tuple[Path, Path]:
    """(firmware ELF, harness) from ``make -C firmware``; fails, never skips, without tools."""
    if shutil.which("avr-gcc") is None:
        pytest.fail(
            "avr-gcc not found: the firmware tests need gcc-avr, avr-libc, simavr, "
            "libsimavr-dev and libelf-dev (run scripts/setup.sh)"
        )
    try:
        return build_firmware()
    except RuntimeError as exc:
        pytest.fail(str(exc))


@pytest.fixture(scope="session")
def firmware_test_hooks(firmware: tuple[Path, Path]) -> tuple[Path, Path]:
    """The firmware built with TEST_HOOKS=1 (a packet that hangs it, for the watchdog)."""
    try:
        return build_firmware(["TEST_HOOKS=1"], build_dir="build/test-hooks")
    except RuntimeError as exc:
        pytest.fail(str(exc))


@pytest.fixture(scope="session")
def firmware_2mbaud(firmware: tuple[Path, Path]) -> tuple[Path, Path]:
    """The firmware built for 2 Mbaud (where the receive ring has the least margin)."""
    try:
        return build_firmware(["BAUD=2000000"], build_dir="build/baud-2000000")
    except RuntimeError as exc:
        pytest.fail(str(exc))


@pytest.fixture
def uno(firmware: tuple[Path, Path], tmp_path: Path) -> Iterator[SimulatedUno]:
    """The firmware running in simavr behind its own pty in tmp_path."""
    elf, sim = firmware
    sim_uno = SimulatedUno(elf, sim, workdir=tmp_path).start()
    try:
        yield sim_uno
    finally:
        sim_uno.stop()
