"""The viewer: a viser server, the scene and GUI on it, and the SLAM worker that feeds them.

``build_app(config, session_factory)`` starts everything and returns an :class:`App`;
:class:`ViewerPublisher` turns the worker's :class:`~app.worker.ViewUpdate` objects into
scene and GUI updates (it runs in the worker thread).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.config import AppConfig
from app.gui import Gui, palette_for
from app.scene import SceneSync, SceneUpdateStats
from app.worker import Session, SessionFactory, SLAMWorker, ViewUpdate
from gs4.data.classes import SCANNET20_CLASSES

log = logging.getLogger("gs4.app")


@dataclass
class PublishStats:
    """What the publisher has sent (read by tests and the benchmark)."""

    updates: int = 0
    splats_sent: int = 0
    chunks_sent: int = 0
    seconds: float = 0.0
    last: SceneUpdateStats | None = None
    last_seconds: float = 0.0
    chunk_updates: list[np.ndarray] = field(default_factory=list)


class ViewerPublisher:
    """Applies worker updates to the shared scene and GUI."""

    def __init__(self, server: viser.ViserServer, scene: SceneSync, gui: Gui, config: AppConfig) -> None:
        self._server = server
        self._scene = scene
        self._gui = gui
        self._config = config
        self._up_set = False
        self.stats = PublishStats()

    def publish(self, update: ViewUpdate) -> None:
        t0 = time.perf_counter()
        scene = self._scene
        if update.reset:
            scene.clear()
            self._up_set = False
        if update.session is not None:
            s = update.session
            scene.set_camera_model(s.K, s.width, s.height)
            scene.set_num_frames(s.num_frames)
            self._gui.set_classes(s.class_names, palette_for(s.class_names))
        if update.state.colour_mode != scene.colour_mode:
            stats = scene.set_colour_mode(update.state.colour_mode)
            self.stats.splats_sent += stats.splats_sent
        if update.chunks is not None:
            stats = scene.update_chunks(update.chunks, update.snapshot)
            self.stats.last = stats
            self.stats.splats_sent += stats.splats_sent
            self.stats.chunks_sent += stats.chunks_sent
            self.stats.chunk_updates.append(update.chunks.copy())
        if update.keyframes is not None:
            scene.update_keyframes(update.keyframes, update.thumbnails)
        if update.trajectory is not None:
            scene.update_trajectory("estimated", update.trajectory)
        if update.reference is not None:
            scene.update_trajectory("reference", update.reference)
        if update.T_world_current is not None:
            if not self._up_set:
                scene.set_world_up(update.T_world_current)
                self._up_set = True
            scene.update_current_camera(update.T_world_current)
            if self._gui.follow_camera:
                self._follow(update.T_world_current)
        if update.panel is not None:
            self._gui.show_panel(update.panel)
        if update.export is not None:
            self._deliver(update.export)
        self._gui.apply_state(update.state)
        dt = time.perf_counter() - t0
        self.stats.updates += 1
        self.stats.seconds += dt
        self.stats.last_seconds = dt

    def _follow(self, T_world_camera: np.ndarray) -> None:
        """Put every tab's camera a little behind and above the current camera."""
        R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
        forward, down = R[:, 2], R[:, 1]
        eye = t - 0.5 * forward - 0.2 * down
        for client in self._server.get_clients().values():
            with client.atomic():
                client.camera.fov = self._scene.camera_fov
                client.camera.position = eye
                client.camera.look_at = t + forward

    def _deliver(self, export: Any) -> None:
        if not export.download or export.client_id is None:
            return
        client = self._server.get_clients().get(export.client_id)
        if client is None:
            return
        main = Path(export.paths[0])
        client.send_file_download(main.name, main.read_bytes(), save_immediately=True)


@dataclass
class App:
    """A running viewer."""

    server: viser.ViserServer
    worker: SLAMWorker
    scene: SceneSync
    gui: Gui
    publisher: ViewerPublisher
    config: AppConfig

    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.server.get_port()}"

    def stop(self) -> None:
        self.worker.stop()
        self.server.stop()


def build_app(config: AppConfig, session_factory: SessionFactory, *, out_dir: str | Path, verbose: bool = False) -> App:
    """Start the viser server, the GUI and the worker (which opens ``config.data``)."""
    server = viser.ViserServer(host=config.host, port=config.port, label="GS4", verbose=verbose)
    server.gui.configure_theme(control_width="large")
    scene = SceneSync(server.scene, config, palette_for(SCANNET20_CLASSES), num_frames=1)
    holder: dict[str, SLAMWorker] = {}
    gui = Gui(server, lambda cmd: holder["worker"].post(cmd), scene, config)
    publisher = ViewerPublisher(server, scene, gui, config)
    worker = SLAMWorker(session_factory, publisher, config, data=config.data, out_dir=out_dir)
    holder["worker"] = worker
    worker.start()
    return App(server=server, worker=worker, scene=scene, gui=gui, publisher=publisher, config=config)


class SequenceView:
    """Every ``stride``-th frame of a sequence, at most ``frames`` of them (0 = all), as
    ``gs4 run`` takes them (``data.stride`` / ``data.frames``); frames keep their own index."""

    def __init__(self, sequence: Any, frames: int = 0, stride: int = 1) -> None:
        self._seq = sequence
        indices = list(range(0, len(sequence), max(1, int(stride))))
        self._indices = indices[:frames] if frames > 0 else indices
        self.K, self.width, self.height = sequence.K, sequence.width, sequence.height
        self.class_names = sequence.class_names
        self.name = getattr(sequence, "name", "")

    def __len__(self) -> int:
        return len(self._indices)

    def __getitem__(self, i: int) -> Any:
        return self._seq[self._indices[i]]


def slam_session_factory(system_config: Any, width: int | None, height: int | None, first: Any = None) -> SessionFactory:
    """Sessions backed by :class:`gs4.slam.system.SLAMSystem` on ``open_sequence(spec)``,
    taking the frames ``system_config.data`` selects.

    ``first`` is an already opened sequence to use for the first spec (the CLI opens it to
    fail fast on a bad path).
    """
    from gs4.data import open_sequence
    from gs4.slam.system import SLAMSystem

    opened = {"seq": first}
    data = system_config.data

    def factory(spec: str) -> Session:
        seq = opened.pop("seq", None) or open_sequence(spec, width=width, height=height)
        if data.frames > 0 or data.stride > 1:
            seq = SequenceView(seq, data.frames, data.stride)
        system = SLAMSystem(system_config, K=seq.K, width=seq.width, height=seq.height, class_names=seq.class_names)
        return Session(spec=spec, sequence=seq, system=system)

    return factory
