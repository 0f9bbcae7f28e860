"""Server settings: defaults, then an optional YAML settings file, then ``FORKLIFT_*`` environment.

One flat ``Settings`` object (pydantic-settings) so that every knob has one name in three places:
the environment (``FORKLIFT_PORT=8080``), the settings file (``port: 8080``) and the command line
(``forklift serve --port 8080``). The CAN keys match the ones the ``forklift can`` commands take,
so switching from the virtual bus to ``socketcan``/``pcan`` is configuration alone.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from pydantic import Field, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    YamlConfigSettingsSource,
)

from robot.vda5050.protocol import redact_url

SETTINGS_FILE_ENV = "FORKLIFT_SETTINGS_FILE"
REPO_ROOT = Path(__file__).resolve().parents[1]


class Settings(BaseSettings):
    """Everything ``forklift serve`` needs to know; see the README's Server section."""

    model_config = SettingsConfigDict(env_prefix="FORKLIFT_", extra="forbid")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    data_dir: Path = Path("data")
    map: Path = REPO_ROOT / "maps" / "service_station.yaml"
    # python-can bus of the drives
    can_interface: str = "virtual"
    can_channel: str = "forklift"
    can_bitrate: int = Field(500_000, gt=0)
    # simulation
    sim: bool = True
    sim_speed: float = Field(1.0, gt=0)
    # robot stack choices (empty: the runtime's defaults); see robot.runtime.config.RuntimeConfig
    backend: str = ""  # auto | direct | can
    planner: str = ""
    controller: str = ""
    sensor: str = ""  # laser | depth
    # the live 3-D view (viser) on its own port; 0 disables it
    viser_port: int = Field(8001, ge=0, le=65535)
    viser_rate_hz: float = Field(12.0, gt=0, le=60)
    # the first admin token; empty: generate one once and print it
    admin_token: str = ""
    # map uploads: largest image (pixels, checked from its header before decoding) and largest
    # upload (bytes: the request body of POST /api/maps and .../zip, the image, and a zip's members
    # inflated, counted while they stream)
    map_max_pixels: int = Field(16_000_000, gt=0)
    map_max_upload_bytes: int = Field(32 * 1024 * 1024, gt=0)
    # request bodies other than map uploads: the most a request may send (413 beyond, counted
    # while reading)
    max_body_bytes: int = Field(1024 * 1024, gt=0)
    # failed authentication: after auth_fail_limit unknown tokens within auth_fail_window_s, the
    # client address gets 429 for auth_block_s (a valid token always gets through)
    auth_fail_limit: int = Field(10, ge=1)
    auth_fail_window_s: float = Field(60.0, gt=0)
    auth_block_s: float = Field(60.0, gt=0)
    # robot process supervision
    restart_delay_s: float = Field(1.0, ge=0)
    # runs: trajectory downsampling (robot-clock seconds between samples)
    trajectory_period_s: float = Field(0.2, gt=0)
    # run recordings (MCAP, <data_dir>/recordings/run-<id>.mcap): on/off, and the most one run's
    # file may grow to (the recording stops there, finished and readable; the run goes on)
    record_runs: bool = True
    recording_max_bytes: int = Field(256 * 1024 * 1024, gt=0)
    # all recordings together: beyond it the oldest are deleted when a run ends
    recordings_max_total_bytes: int = Field(4 * 1024**3, gt=0)
    # teleop deadman (seconds without a new command before the robot stops)
    teleop_deadman_s: float = Field(0.5, gt=0, le=5.0)
    # the file `forklift calibrate` writes (wheel radius); empty: <data_dir>/robot_calibration.yaml
    # when that exists, else the nominal figures
    calibration: Path | None = None
    # VDA 5050 over MQTT: the robot process is a VDA 5050 vehicle. mqtt_url names an external
    # broker (mqtt://[user:password@]host[:port], mqtts:// for TLS); empty: `forklift serve` starts
    # an embedded broker on 127.0.0.1:mqtt_port (0: no broker, VDA 5050 off)
    mqtt_url: str = ""
    mqtt_port: int = Field(1883, ge=0, le=65535)
    mqtt_tls_ca_file: str = ""  # CA bundle for mqtts:// ("" : the system's)
    mqtt_tls_insecure: bool = False  # accept any broker certificate (testing only)
    vda5050_version: str = Field("3.0.0", pattern=r"^(3\.0\.0|2\.0\.0)$")
    vda5050_interface: str = ""  # topic's first level; "": vda5050 (3.0.0) or uagv (2.0.0)
    vda5050_manufacturer: str = "forklift-station"
    robot_serial: str = "FL-1"  # the forklift's serialNumber (topic level and header)
    # several simulated forklifts in one world (server.fleet_world): robots > 1 starts that many
    # robot processes, serials <fleet_serial_prefix>1.. (robot_serial is then unused), started at
    # fleet_starts (station names or x,y,yaw separated by ';'), else the map's start, start_2, ...
    robots: int = Field(1, ge=1, le=8)
    fleet_serial_prefix: str = Field("FL-", pattern=r"^[A-Za-z0-9_.:\-]*$")
    fleet_starts: str = ""
    # the battery-exchange station (figures *assumed*, see docs/server.md): packs seeded into the
    # slots at the first start (the rest stay free), their state of charge and capacity, the
    # slot charger, the state of charge van packs arrive with (drawn uniformly), the least a pack
    # may have to go into a van, and how far a pack may be off its slot when it is set down
    station_seed_packs: int = Field(5, ge=0, le=1000)
    station_seed_soc: float = Field(95.0, ge=0, le=100)
    station_pack_kwh: float = Field(40.0, gt=0, le=1000)
    station_charger_kw: float = Field(50.0, gt=0, le=10_000)
    station_van_soc_min: float = Field(10.0, ge=0, le=100)
    station_van_soc_max: float = Field(40.0, ge=0, le=100)
    station_min_swap_soc: float = Field(80.0, ge=0, le=100)
    station_drop_tolerance_m: float = Field(0.03, gt=0, le=0.5)
    station_drop_tolerance_rad: float = Field(0.035, gt=0, le=1.0)
    station_seed: int = 0  # the random draws (van state of charge); one seed, one history
    # static console directory
    web_dir: Path = REPO_ROOT / "web"
    log_level: str = "info"

    @field_validator("sim_speed")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("sim_speed must be a finite positive number")
        return v

    @model_validator(mode="after")
    def _van_soc_range(self) -> Settings:
        if self.station_van_soc_min > self.station_van_soc_max:
            raise ValueError(
                f"station_van_soc_min ({self.station_van_soc_min}) exceeds station_van_soc_max "
                f"({self.station_van_soc_max})"
            )
        return self

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        path = os.environ.get(SETTINGS_FILE_ENV, "")
        if path:
            if not Path(path).is_file():
                raise ValueError(f"{SETTINGS_FILE_ENV}={path!r} is not a file")
            sources.append(YamlConfigSettingsSource(settings_cls, yaml_file=path))
        return tuple(sources)

    @property
    def db_path(self) -> Path:
        return self.data_dir / "forklift.sqlite"

    @property
    def calibration_path(self) -> Path | None:
        """The calibration to apply: the one named (it must exist), else the data dir's, if any."""
        if self.calibration is not None:
            if not self.calibration.is_file():
                raise ValueError(f"calibration file {self.calibration} does not exist")
            return self.calibration
        default = self.data_dir / "robot_calibration.yaml"
        return default if default.is_file() else None

    def public_dict(self) -> dict[str, Any]:
        """The settings without the secrets (for logs and ``/api/health``)."""
        d = self.model_dump(mode="json")
        d.pop("admin_token", None)
        if d.get("mqtt_url"):
            d["mqtt_url"] = redact_url(d["mqtt_url"])
        return d


def load_settings(settings_file: str | None = None, **overrides: Any) -> Settings:
    """Settings from (highest first) ``overrides``, the environment, then ``settings_file``.

    ``settings_file`` defaults to ``$FORKLIFT_SETTINGS_FILE``; ``None`` values in ``overrides``
    are ignored so a command-line parser can pass every option through.
    """
    clean = {k: v for k, v in overrides.items() if v is not None}
    if settings_file:
        old = os.environ.get(SETTINGS_FILE_ENV)
        os.environ[SETTINGS_FILE_ENV] = str(settings_file)
        try:
            return Settings(**clean)
        finally:
            if old is None:
                os.environ.pop(SETTINGS_FILE_ENV, None)
            else:
                os.environ[SETTINGS_FILE_ENV] = old
    return Settings(**clean)
