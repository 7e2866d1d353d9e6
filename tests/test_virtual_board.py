"""The virtual board in simavr: the AVR HAL's TWI, encoder ISRs and PWM outputs against
a register-level MPU-6050, quadrature edges and pin measurements; the UART on a pty."""

from __future__ import annotations

import dataclasses
import os
import select
import struct
from pathlib import Path

import pytest

from twsbr.codegen.build import FIRMWARE, build_avr_firmware, build_avr_program
from twsbr.hil.protocol import Parser, encode
from twsbr.hil.simavr import UNO_PINS, BoardPins, SimavrError, VirtualBoard

ROOT = Path(__file__).resolve().parent.parent
GEN = ROOT / "firmware/generated"
STEP = 1 / 256  # one 8-bit PWM step as a fraction of the period
PWM_CYCLES = 160_000 / 2048  # Timer0 cycles (clk/8, 256 counts) in a 10 ms period: 78.125


@pytest.fixture(scope="module")
def hal_elf(tmp_path_factory):
    """tests/c/hal_board_avr.c: hal_init, then hal_sensors / hal_motors on request."""
    out = tmp_path_factory.mktemp("hal") / "hal_board.elf"
    return build_avr_program(GEN, [ROOT / "tests/c/hal_board_avr.c", FIRMWARE / "hal/avr/hal_avr.c"], out,
                             with_float=False, defines=("TWSBR_LINK_KIND=0",))


@pytest.fixture
def board(hal_elf, sim_tools):
    with VirtualBoard(hal_elf, sim_tools[0]) as b:
        b.run_period()  # boot: hal_init
        yield b


def sensors(b: VirtualBoard) -> tuple[int, ...]:
    """hal_sensors() in the next period: (enc_l, enc_r, gyro_y, acc_x, acc_z)."""
    b.feed(b"S")
    p = b.run_period()
    assert len(p.uart) == 11 and p.uart[:1] == b"S", p.uart
    return struct.unpack("<5h", p.uart[1:])


def request(b: VirtualBoard, msg: bytes) -> None:
    b.feed(msg)
    assert b.run_period().uart == msg[:1]


def x2_count(edges: int) -> int:
    """hal_avr.c's x2 decoding: one count per channel-A edge, from position 0 (A = B = 0)."""
    n = -((-edges) // 2)  # A changes between positions 2k and 2k + 1
    return (n + 32768) % 65536 - 32768  # the firmware's counters wrap as int16


def test_hal_sensors_reads_the_virtual_imu(board):
    cfg = board.imu_config()
    assert cfg.sleeping and cfg.pwr_mgmt_1 == 0x40 and cfg.acks == 0  # the chip's reset state
    for ax, ay, az, gx, gy, gz in [(1, 2, 3, 4, -5, 6), (-16384, 7, 16384, -1, 131, 9), (32767, 0, -32768, 0, -32768, 0)]:
        board.set_imu(ax, ay, az, gx, gy, gz)
        assert sensors(board)[2:] == (gy, ax, az)
    cfg = board.imu_config()
    # what hal_avr.c configured: awake, +-250 deg/s, +-2 g; three register writes, then 14-byte bursts
    assert not cfg.sleeping and (cfg.gyro_range_dps, cfg.accel_range_g) == (250, 2)
    assert (cfg.bytes_written, cfg.bytes_read, cfg.acks, cfg.nacks) == (3, 3 * 14, 3 + 3 * 2, 0)
    with pytest.raises(SimavrError, match="int16"):
        board.set_imu(40000, 0, 0, 0, 0, 0)


def test_a_wrong_imu_address_is_nacked_and_visible(hal_elf, sim_tools):
    with VirtualBoard(hal_elf, sim_tools[0], dataclasses.replace(UNO_PINS, imu_address=0x69)) as b:
        b.run_period()
        b.set_imu(1000, 2, 3, 4, 5, 6)
        got = sensors(b)[2:]
        cfg = b.imu_config()
    assert cfg.acks == 0 and cfg.nacks == 5 and cfg.sleeping and cfg.bytes_read == 0
    # hal_avr.c does not check TWSR: it returns the SLA+R byte left in TWDR (0xD1 0xD1), not the sensor
    assert got == (-11823,) * 3
    with pytest.raises(SimavrError, match="0x68 .AD0 low. or 0x69"):
        VirtualBoard(hal_elf, sim_tools[0], dataclasses.replace(UNO_PINS, imu_address=0x50))


def test_encoder_edges_are_counted_with_their_sign(board):
    request(board, b"M" + struct.pack("<hh", 2000, -3000))  # the PWM ISR runs meanwhile
    lim = board.edge_limit
    assert lim == 400  # 25 us apart in a 10 ms period
    # (left, right) positions in quadrature edges: both directions, reversals, odd counts, the limit
    path = [(7, -3), (100, -100), (-37, 250), (-37 + lim, 250 - lim), (-37, 250), (5, 5)]
    for pos in path:
        board.set_encoders(*pos)
        board.run_period()  # the edges, spread over the period
        assert sensors(board)[:2] == tuple(map(x2_count, pos)), pos
    # at the limit every period, both wheels at once (the INT ISRs wait behind each other)
    left, right = path[-1]
    for k in range(12):
        left += lim if k % 3 else -lim
        right -= lim
        board.set_encoders(left, right)
        board.run_period()
    assert sensors(board)[:2] == (x2_count(left), x2_count(right))
    board.set_encoders(left + lim + 1, right)
    with pytest.raises(SimavrError, match="left encoder: 401 edges .* at most 400 fit, one per 25 us"):
        board.run_period()


def test_pwm_duty_is_measured_back_from_the_pins(board):
    """hal_motors(duty) against the time-average of the PWM and direction pins.

    Fast PWM keeps OC0x high for OCR + 1 of 256 counts, so a duty d (Q4 PWM steps) gives
    (d/16 + 1)/256 while driving, 0 at 0 (hal_avr.c disconnects the pin).  The sigma-delta
    sum of the dithered OCR over any run of PWM cycles is within one step of the mean, so
    over 78.125 cycles the average is within 1/78 step of it, plus 1/78 step for a cycle the
    window cuts; the window's 0.125-cycle remainder adds up to 0.125/78.125 of a full
    period at either level: 0.41 max(D, 1 - D) steps.  Eight windows are 625 cycles exactly:
    that term cancels and the mean is within 2/625 step.
    """
    for d in (0, 16, 8, -8, 1000, -2000, 2047, 4064, 4069, 4080, -4080):
        request(board, b"M" + struct.pack("<hh", d, -d))
        board.run_period()  # the window of the change
        periods = [board.run_period() for _ in range(8)]
        D = (abs(d) / 16 + 1) * STEP if d else 0.0
        want = (D, -D) if d >= 0 else (-D, D)  # right = -d; direction high = forward
        tol = (2 / PWM_CYCLES + 0.125 / PWM_CYCLES * 256 * max(D, 1 - D)) * STEP
        dirs = (1.0, 0.0) if d > 0 else (0.0, 1.0) if d else (1.0, 1.0)  # hal_motors(0) counts as forward
        for p in periods:
            assert (p.pins["left"]["dir"], p.pins["right"]["dir"]) == dirs
            for w in (0, 1):
                if D in (0.0, 1.0):
                    assert p.duty[w] == want[w], (d, w)  # off and full scale are exact
                assert abs(p.duty[w] - want[w]) <= tol, (d, w, p.duty)
        for w in (0, 1):
            mean = sum(p.duty[w] for p in periods) / 8
            assert abs(mean - want[w]) <= 2 / 625 * STEP, (d, w, mean)


def test_driver_kinds_from_the_joint_pin_states(hal_elf, sim_tools):
    """The HAL's pins read as an L298N (IN1/IN2 both PWM) and a TB6612 (PWM + IN1 + IN2) wheel."""
    pins = BoardPins.from_dict({
        "left": {"driver": "dual_pwm", "in1": "PD6", "in2": "PB1", "enc_a": "PD2", "enc_b": "PD4"},
        "right": {"driver": "pwm_in1_in2", "pwm": "PD5", "in1": "PD7", "in2": "PB0", "enc_a": "PD3", "enc_b": "PC0"},
    })
    with VirtualBoard(hal_elf, sim_tools[0], pins) as b:
        b.run_period()
        duty = []
        for cmd in ((1600, -800), (-1600, 800)):  # PD6 101/256, PD5 51/256; PD7 / PB0 as the signs say
            request(b, b"M" + struct.pack("<hh", *cmd))
            b.run_period()
            duty.append(b.run_period())
    for p in duty:  # PB1 is an input: IN2 low
        assert p.pins["left"]["in2"] == 0.0 and p.duty[0] == p.pins["left"]["in1"]
        assert abs(p.duty[0] - 101 * STEP) < 0.5 * STEP
    assert duty[0].pins["right"]["in1"] == 1.0 and duty[0].pins["right"]["in2"] == 0.0
    assert duty[0].duty[1] == duty[0].pins["right"]["pwm"] and abs(duty[0].duty[1] - 51 * STEP) < 0.5 * STEP
    assert duty[1].duty[1] == -duty[1].pins["right"]["pwm"]  # IN1 low, IN2 high: reverse


def test_pwm_outside_the_model_is_refused(board):
    request(board, b"M" + struct.pack("<hh", 1000, 1000))
    board.feed(b"W" + bytes([0x44, 0xA1]))  # TCCR0A: COM0A1 | COM0B1, WGM 1 (phase-correct PWM)
    with pytest.raises(SimavrError, match=r"PD6 is OC0A and Timer0 drives it in WGM 1, clock select 2: .* fast PWM"):
        board.run_period()


def test_pin_maps_are_data():
    assert UNO_PINS.left.outputs[0][1].port == "D" and str(UNO_PINS.right.outputs[1][1]) == "PB0"
    bad = {"left": {"driver": "pwm_dir", "pwm": "PD6", "dir": "PD7", "enc_a": "PD2", "enc_b": "PD4"}}
    with pytest.raises(SimavrError, match="no \\[right\\] wheel"):
        BoardPins.from_dict(bad)
    with pytest.raises(SimavrError, match="PD6 is both left.pwm and right.pwm"):
        BoardPins.from_dict({**bad, "right": {**bad["left"], "dir": "PB0", "enc_a": "PD3", "enc_b": "PC0"}})
    with pytest.raises(SimavrError, match="expected one of pwm_dir, dual_pwm, pwm_in1_in2"):
        BoardPins.from_dict({**bad, "right": {**bad["left"], "driver": "l293"}})
    with pytest.raises(SimavrError, match="pin 'D9'"):
        BoardPins.from_dict({**bad, "right": {**bad["left"], "pwm": "D9"}})


def test_the_pty_bridge_carries_a_frame_end_to_end(sim_tools, tmp_path):
    """The flashed image on the board, a sample written to the pty's slave, its answer read there."""
    img = build_avr_firmware(GEN, tmp_path)
    with VirtualBoard(img.elf, sim_tools[0], pty=True) as b:
        fd = os.open(b.pty_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            b.run_period()
            os.write(fd, encode("state_a", 1, theta=0, psi=164, dtheta=0) + encode("state_b", 2, dpsi=0, phi=0, dphi=0))
            parser, frames = Parser(accept_direction="fw"), []
            for _ in range(100):  # periods, not seconds: the pty is polled in emulated time
                assert b.run_period().uart == b""  # the firmware's bytes went to the pty
                if select.select([fd], [], [], 0.001)[0]:
                    frames += parser.feed(os.read(fd, 4096))
                if len(frames) >= 2:
                    break
            assert b.pty_dropped == 0
        finally:
            os.close(fd)
    assert [f.name for f in frames] == ["command", "telemetry"]
    assert frames[0]["ack"] == frames[1]["ack"] == 2  # the seq of state_b: the sample was received whole
