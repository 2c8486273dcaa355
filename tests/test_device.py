from hannes_imitation import device
from hannes_imitation.device import CAMERA, DOFS, TELEOP_KEYS, ControlType, KeyAction


def test_dofs_match_the_paper():
    hand, fe, ps = DOFS
    assert [d.label for d in DOFS] == ["Hand O/C", "Wrist F/E", "Wrist P/S"]
    assert (hand.low, hand.high, hand.control) == (0, 100, ControlType.POSITION)
    assert (fe.low, fe.high, fe.control) == (0, 100, ControlType.POSITION)
    assert (ps.low, ps.high, ps.control) == (-30, 30, ControlType.VELOCITY)
    assert [d.span for d in DOFS] == [100, 100, 60]
    assert [d.has_encoder for d in DOFS] == [True, True, False]


def test_store_and_raw_keys_follow_the_authors_names():
    assert [d.action_key for d in DOFS] == [
        "ref_move_hand",
        "ref_move_wrist_FE",
        "ref_move_wrist_PS",
    ]
    assert [d.encoder_key for d in device.ENCODED_DOFS] == ["mes_hand", "mes_wrist_FE"]
    assert device.WRIST_PS.encoder_key is None
    assert device.HAND.raw_encoder_key == "joints/hand/position"
    assert device.WRIST_PS.raw_reference_key == "references/wrist_PS"


def test_rates_and_camera_geometry():
    assert device.CONTROL_RATE_HZ == 20 and device.CONTROL_PERIOD_S == 0.05
    assert CAMERA.raw_shape == (480, 640, 3) and CAMERA.policy_shape == (96, 128, 3)
    assert CAMERA.raw_width * CAMERA.scale == CAMERA.policy_width
    assert CAMERA.raw_height * CAMERA.scale == CAMERA.policy_height
    assert CAMERA.rotation_deg == 180
    assert (CAMERA.raw_channel_order, CAMERA.policy_channel_order) == ("BGR", "RGB")


def test_teleop_key_map_is_the_authors():
    steps = {k: (b.dof.name, b.action, b.value) for k, b in TELEOP_KEYS.items()}
    assert steps == {
        "q": ("hand", KeyAction.STEP, 3),
        "w": ("hand", KeyAction.STEP, -3),
        "a": ("wrist_FE", KeyAction.STEP, -3),
        "s": ("wrist_FE", KeyAction.STEP, 3),
        "z": ("wrist_PS", KeyAction.HOLD_VELOCITY, 30),
        "x": ("wrist_PS", KeyAction.HOLD_VELOCITY, -30),
    }
    assert device.TRIAL_START_KEY == "enter"
    for binding in TELEOP_KEYS.values():
        if binding.action is KeyAction.HOLD_VELOCITY:  # a held key commands a valid velocity
            assert binding.dof.control is ControlType.VELOCITY
            assert binding.dof.low <= binding.value <= binding.dof.high
        else:  # a pressed key steps a position set-point
            assert binding.dof.control is ControlType.POSITION


def test_a_ps_command_turns_the_wrist_until_the_end_of_its_range():
    assert device.wrist_ps_after(0.0, 30.0) == 4.5  # 90 degrees/s for one 50 ms tick
    assert device.wrist_ps_after(10.0, -30.0, seconds=1.0) == -80.0
    assert device.wrist_ps_after(88.0, 30.0) == device.WRIST_PS_RANGE_DEG[1]
