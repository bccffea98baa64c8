"""Every range the schema names, tried just inside and just outside: the config that is one step
too far says so with file, line and key, and the one just inside loads."""

from __future__ import annotations

import pytest

from movitd import config
from movitd.config import ConfigError

REF = "markers:\n  reference: {id: 0, size_mm: 60}\n"


def load(text: str) -> config.Config:
    return config.parse(text, source="m.yaml", live_camera=False)


def error(text: str) -> str:
    with pytest.raises(ConfigError) as e:
        load(text)
    return str(e.value)


def bracelet(ids: str) -> str:
    return f"markers:\n  reference: {{id: 0, size_mm: 60}}\n  bracelets:\n    w: {{ids: {ids}, diameter_mm: 32}}\n"


# --- marker ids: 0 .. dictionary size - 1 -------------------------------------------------------

def test_the_last_id_of_the_dictionary_is_accepted_and_its_size_is_not():
    assert load(bracelet("[47, 48, 49]")).markers.bracelets["w"].ids == (47, 48, 49)
    assert "m.yaml:4: markers.bracelets.w.ids[2]: id 50 is not in DICT_4X4_50 (ids 0..49)" in error(bracelet("[48, 49, 50]"))


@pytest.mark.parametrize("where", ["reference: {id: %d, size_mm: 60}", "singles: {s: {id: %d, size_mm: 20}}"])
def test_every_kind_of_marker_is_checked_against_the_dictionary_size(where):
    text = "markers:\n  reference: {id: 0, size_mm: 60}\n  bracelets: {}\n  " + where
    if where.startswith("reference"):
        text = "markers:\n  bracelets: {}\n  " + where
    assert load(text % 49)
    assert "is not in DICT_4X4_50 (ids 0..49)" in error(text % 50)


def test_a_bigger_dictionary_takes_bigger_ids():
    text = bracelet("[97, 98, 99]").replace("markers:\n", "markers:\n  dictionary: DICT_4X4_100\n")
    assert load(text).markers.dictionary == "DICT_4X4_100"
    assert "not in DICT_4X4_100 (ids 0..99)" in error(text.replace("99]", "100]"))


def test_a_negative_or_repeated_id_is_refused():
    assert "ids must be >= 0" in error(bracelet("[-1, 2, 3]"))
    assert "an id appears twice" in error(bracelet("[2, 2, 3]"))


# --- a bracelet has at least 3 faces ------------------------------------------------------------

def test_a_bracelet_of_3_faces_is_accepted_and_of_2_is_not():
    assert len(load(bracelet("[1, 2, 3]")).markers.bracelets["w"].ids) == 3
    assert "m.yaml:4: markers.bracelets.w.ids: a bracelet needs at least 3 faces, got 2" in error(bracelet("[1, 2]"))
    assert "at least 3 faces, got 1" in error(bracelet("[1]"))


# --- ports and numbers --------------------------------------------------------------------------

@pytest.mark.parametrize("port, ok", [(0, False), (1, True), (65535, True), (65536, False)])
def test_ports_are_1_to_65535(port, ok):
    for text in (REF + f"outputs:\n  - {{type: udp, port: {port}}}\n", REF + f"health: {{port: {port}}}\n"):
        if ok:
            load(text)
        else:
            assert f"must be a port number 1..65535, got {port}" in error(text)


def test_true_is_not_a_number_and_1_is_not_true():
    assert "m.yaml:4: outputs[0].port: must be an integer, got True" in error(REF + "outputs:\n  - {type: udp, port: true}\n")
    assert "camera.fps: must be a number, got True" in error(REF + "camera: {fps: yes}\n")
    assert "camera.loop: must be true or false, got 1" in error(REF + "camera: {loop: 1}\n")


def test_an_integer_is_a_number_but_a_number_is_not_an_integer():
    assert load(REF + "camera: {fps: 30}\n").camera.fps == 30.0
    assert isinstance(load(REF + "camera: {fps: 30}\n").camera.fps, float)
    assert "camera.exposure_us: must be an integer, got 1.5" in error(REF + "camera: {exposure_us: 1.5}\n")


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf"])
def test_numbers_must_be_finite(value):
    assert "must be a finite number" in error(REF + f"motion: {{max_speed_mm_s: {value}}}\n")


def test_positive_means_above_zero_and_non_negative_takes_zero():
    assert "camera.fps: must be > 0, got 0" in error(REF + "camera: {fps: 0}\n")
    assert load(REF + "camera: {fps: 0.001}\n").camera.fps == 0.001
    assert load(REF + "camera: {synthetic: {noise: 0}}\n").camera.synthetic.noise == 0.0
    assert "camera.synthetic.noise: must be >= 0, got -0.1" in error(REF + "camera: {synthetic: {noise: -0.1}}\n")


def test_the_camera_and_reference_timeouts_are_two_keys_that_land_in_their_own_fields():
    cfg = load(REF + "camera: {timeout_s: 1.5}\nhealth: {reference_timeout_s: 3.5}\n")
    assert (cfg.camera.timeout_s, cfg.health.reference_timeout_s) == (1.5, 3.5)
    assert config.CameraConfig().timeout_s == 2.0 and config.HealthConfig().reference_timeout_s == 2.0


def test_mode_is_two_positive_sizes():
    assert load(REF + "camera: {mode: [640, 480]}\n").camera.mode == (640, 480)
    assert "camera.mode: must be a list of 2 values, got 3" in error(REF + "camera: {mode: [640, 480, 3]}\n")
    assert "must be [width, height] > 0, got [0, 480]" in error(REF + "camera: {mode: [0, 480]}\n")


@pytest.mark.parametrize("window, ok", [("[0, 0.1]", True), ("[1, 1]", False), ("[-0.1, 1]", False), ("[2, 1]", False)])
def test_a_hidden_window_starts_at_or_after_0_and_ends_after_it_starts(window, ok):
    text = REF + f"camera: {{synthetic: {{hide_markers_s: {window}}}}}\n"
    if ok:
        assert load(text).camera.synthetic.hide_markers_s == (0.0, 0.1)
    else:
        assert "hide_markers_s: must be [start_s, end_s] with 0 <= start < end" in error(text)


# --- reference bodies ---------------------------------------------------------------------------

def body(extra: str) -> str:
    return "markers:\n  bracelets: {}\n  reference: {size_mm: 30, " + extra + "}\n"


@pytest.mark.parametrize("fold, ok", [(60, True), (150, True), (59.9, False), (150.1, False)])
def test_a_tent_folds_60_to_150_degrees(fold, ok):
    text = body(f"ids: [0, 1], layout: tent, fold_deg: {fold}")
    if ok:
        assert load(text).markers.reference.fold_deg == fold
    else:
        assert "fold_deg: must be 60..150 degrees" in error(text)


def test_a_board_pitch_of_exactly_the_printed_face_is_accepted_and_less_overlaps():
    """The printed face is 8q; size_mm is the black square, 6q: 30 mm -> 40 mm."""
    assert load(body("ids: [0, 1], layout: board, spacing_mm: 40")).markers.reference.spacing_mm == 40
    msg = error(body("ids: [0, 1], layout: board, spacing_mm: 39.9"))
    assert "faces would overlap: the pitch must be >= the printed face (8q = 40.00 mm), got 39.9" in msg


def test_a_tent_has_exactly_2_faces_and_a_board_at_least_2():
    assert "a tent has 2 faces, got 3" in error(body("ids: [0, 1, 2], layout: tent"))
    assert "a board needs at least 2 faces, got 1" in error(body("ids: [0], layout: board"))
    assert load(body("ids: [0, 1, 2, 3], layout: board, columns: 2")).markers.reference.columns == 2
    assert "4 faces do not fill rows of 3" in error(body("ids: [0, 1, 2, 3], layout: board, columns: 3"))


def test_a_reference_is_either_one_marker_or_a_body():
    assert "not both" in error("markers:\n  bracelets: {}\n  reference: {id: 0, ids: [1, 2], size_mm: 30, layout: tent}\n")
    assert "not neither" in error("markers:\n  bracelets: {}\n  reference: {size_mm: 30}\n")
    assert "only a reference body" in error("markers:\n  bracelets: {}\n  reference: {id: 0, size_mm: 30, layout: tent}\n")
    assert "missing (required with ids)" in error(body("ids: [0, 1]"))


def test_a_key_twice_and_a_single_named_like_a_bracelet_are_refused():
    assert "m.yaml:5: camera.fps: appears twice" in error(REF + "camera:\n  fps: 30\n  fps: 40\n")
    text = bracelet("[1, 2, 3]") + "  singles: {w: {id: 9, size_mm: 20}}\n"
    assert "markers.singles.w: name already used by a bracelet" in error(text)


def test_the_images_backend_needs_a_path_only_for_a_live_camera():
    text = REF + "camera: {backend: images}\n"
    assert load(text).camera.path is None
    with pytest.raises(ConfigError, match="camera.path: the images backend needs a folder or video file"):
        config.parse(text, source="m.yaml")


def test_health_binds_to_an_ip_address_or_localhost():
    assert load(REF + "health: {bind: localhost}\n").health.bind == "localhost"
    assert load(REF + "health: {bind: '::1'}\n").health.bind == "::1"
    assert "must be an IP address" in error(REF + "health: {bind: example.org}\n")


def test_messages_end_with_what_is_wrong_and_point_at_the_line():
    assert error(REF + "outputs:\n  - {type: udp, port: 0}\n") == \
        "m.yaml:4: outputs[0].port: must be a port number 1..65535, got 0"
    assert error(REF + "camera: {synthetic: {noise: -0.5}}\n") == "m.yaml:3: camera.synthetic.noise: must be >= 0, got -0.5"
    assert error(body("ids: [0, 1], layout: tent, fold_deg: 50")) == \
        "m.yaml:3: markers.reference.fold_deg: must be 60..150 degrees (90-120 recommended), got 50"
    assert error("markers:\n  bracelets: {}\n  reference: {size_mm: 30}\n") == \
        "m.yaml:3: markers.reference: give either id (one flat marker) or ids and layout (a rigid body), not neither"
    text = bracelet("[1, 2, 3]") + "  singles:\n    w: {id: 9, size_mm: 20}\n"
    assert error(text) == "m.yaml:6: markers.singles.w: name already used by a bracelet"


def test_the_defaults_the_docs_promise():
    """Health on localhost without a token, no HMAC key, the dissertation's limbs and speeds."""
    h = config.HealthConfig()
    assert (h.enabled, h.bind, h.port, h.token_file, h.reference_timeout_s) == (True, "127.0.0.1", 8080, None, 2.0)
    assert config.AuthConfig().key_file is None
    m = config.MotionConfig()
    assert (m.max_speed_mm_s, m.blur_gamma) == (304.0, 0.5)
    c = config.CameraConfig()
    assert (c.backend, c.fps, c.mode, c.gain, c.timeout_s) == ("synthetic", 40.0, (1296, 972), 2.0, 2.0)
    s = config.SyntheticConfig()
    assert (s.age_group, s.cycle_s, s.noise, s.blur_samples, s.cache_mb) == ("9-11", 1.6, 1.0, 6, 48.0)
    assert config.StatusConfig().interval_s == 5.0
    u = config.UdpOutput(type="udp")
    assert (u.host, u.port, u.format, u.ttl, u.broadcast) == ("127.0.0.1", 5005, "json", 1, False)
    assert (config.SerialOutput(type="serial").baud, config.SerialOutput(type="serial").queue) == (115200, 8)
    assert config.FileOutput(type="file").rotate_mb == 64.0
    assert config.MarkersConfig(reference=config.ReferenceConfig(size_mm=60.0, id=0)).dictionary == "DICT_4X4_50"


def test_a_literal_typo_gets_a_suggestion_and_a_missing_type_says_which_types_there_are():
    assert error(REF + "camera: {backend: picamera}\n") == \
        "m.yaml:3: camera.backend: must be one of picamera2, opencv, images, synthetic; got 'picamera' (did you mean 'picamera2'?)"
    assert error(REF + "outputs:\n  - {port: 5}\n") == "m.yaml:4: outputs[0].type: missing; one of udp, serial, file"
    assert error(REF + "outputs: {type: udp}\n") == "m.yaml:3: outputs: must be a list, got a mapping"
