import json

import pytest

from services.camera.settings import CameraSettings
from shared.bus import BusSettings
from shared.config import ConfigError, env_overrides, load_settings, set_overrides


def test_defaults_work_without_a_file():
    s = load_settings(CameraSettings)
    assert s.source.type == "synthetic"
    assert s.bus.mode == "client" and s.bus.connect == ["tcp/127.0.0.1:7447"] and not s.bus.multicast


def test_toml_file_then_environment_then_overrides(tmp_path):
    path = tmp_path / "camera.toml"
    path.write_text('fps = 5\njpeg_quality = 70\n[source]\ntype = "folder"\npath = "/data"\nloop = true\n')
    env = {"BIOMOW_CAMERA__JPEG_QUALITY": "80", "BIOMOW_CAMERA__BUS__CONNECT": '["tcp/127.0.0.1:9000"]', "OTHER": "x"}
    s = load_settings(CameraSettings, path, env_prefix="BIOMOW_CAMERA", environ=env, overrides={"fps": 2})
    assert s.fps == 2 and s.jpeg_quality == 80
    assert s.source.type == "folder" and s.source.loop is True
    assert s.bus.connect == ["tcp/127.0.0.1:9000"]


def test_json_file(tmp_path):
    path = tmp_path / "camera.json"
    path.write_text(json.dumps({"source": {"type": "video", "path": "a.mp4"}}))
    assert load_settings(CameraSettings, path).source.type == "video"


@pytest.mark.parametrize(
    "text, words",
    [
        pytest.param("fps = -1", "fps", id="out-of-range"),
        pytest.param('[source]\ntype = "webcam"', "source", id="unknown-backend"),
        pytest.param("colour = 3", "colour", id="unknown-field"),
        pytest.param("fps = [", "not valid TOML", id="broken-toml"),
        pytest.param('[bus]\nmode = "server"', "bus.mode", id="bad-bus-mode"),
        pytest.param('[bus]\nconnect = ["127.0.0.1:7447"]', "tcp/127.0.0.1:7447", id="bad-endpoint"),
    ],
)
def test_bad_settings_name_the_field(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=words):
        load_settings(CameraSettings, path)


def test_missing_file_says_where_it_looked(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_settings(CameraSettings, tmp_path / "nope.toml")


def test_env_and_set_parsing():
    assert env_overrides("P", {"P__A__B": "1", "P__C": "text", "Q__D": "2"}) == {"a": {"b": 1}, "c": "text"}
    assert set_overrides(["source.type=folder", "fps=2.5"]) == {"source": {"type": "folder"}, "fps": 2.5}
    with pytest.raises(ConfigError, match="key=value"):
        set_overrides(["novalue"])


def test_bus_settings_become_a_loopback_zenoh_config():
    conf = BusSettings().to_zenoh()
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == []
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    router = BusSettings(mode="router").to_zenoh()
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    peer = BusSettings(mode="peer").to_zenoh()
    assert json.loads(peer.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
