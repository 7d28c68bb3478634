"""One Optuna study shared by training workers on any machine: Optuna's gRPC storage proxy in
front of an RDB study, with Optuna's heartbeat kept for the workers from their liveliness.

Workers reach the study through `grpc://HOST:PORT` (optuna.storages.GrpcStorageProxy) and need
no database access.  The proxy's client does not take part in Optuna's heartbeat, so the server
keeps it for them: every HEARTBEAT_S it records a heartbeat for each running trial whose worker
(the trial's `worker` attribute) holds its liveliness token on the bus, and asks Optuna to fail
the trials whose heartbeat is older than GRACE_S (`fail_stale_trials`).  A failed trial is
retried by Optuna's RetryFailedTrialCallback: a copy with the same parameters waits in the study
and the next free worker runs it, so a lost worker costs the study no budget silently.

`beamlock tune --remote` runs one in its own process for the study it drives;
`python -m trainer_svc.study` runs one as a service of its own (compose's `study`), which
`beamlock tune --remote --storage grpc://HOST:PORT` then uses.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from services.bus import Bus, Worker

log = logging.getLogger(__name__)
HEARTBEAT_S = 2
GRACE_S = 6      # three missed heartbeats: a trial is failed 4-8 s after its worker's token went
MAX_RETRY = 3    # retries of one trial's parameters


class StudyServer:
    def __init__(self, db_path: str | Path, bus: Bus, host: str = "127.0.0.1", port: int = 0,
                 advertise: str | None = None, heartbeat_s: int = HEARTBEAT_S, grace_s: int = GRACE_S,
                 max_retry: int = MAX_RETRY):
        import optuna
        from optuna.storages import RDBStorage, RetryFailedTrialCallback
        from optuna.storages._grpc.server import make_server

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        Path(db_path).parent.mkdir(parents=True, exist_ok=True)
        self.storage = RDBStorage(f"sqlite:///{Path(db_path).resolve()}", heartbeat_interval=heartbeat_s,
                                  grace_period=grace_s, failed_trial_callback=RetryFailedTrialCallback(max_retry))
        if port == 0:
            from services.launcher import free_port

            port = free_port()
        self.server = make_server(self.storage, host, port)
        self.port = port
        self.server.start()
        self.url = f"grpc://{advertise or host}:{self.port}"
        self.heartbeat_s = heartbeat_s
        self.live: set[str] = set()
        self.beaten: set[int] = set()  # trials with a heartbeat record (so they can go stale)
        self.failed: list[int] = []    # trial numbers Optuna failed as stale
        self._lock = threading.Lock()
        self._watcher = Worker("study-liveliness")
        bus.watch_liveliness(bus.keys.alive_of("worker"), self._on_token, self._watcher)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="study-heartbeat", daemon=True)
        self._thread.start()
        log.info("study server at %s (%s)", self.url, db_path)

    def _on_token(self, parts, alive: bool) -> None:
        with self._lock:
            (self.live.add if alive else self.live.discard)(parts.name)

    def _loop(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            try:
                self.pulse()
            except Exception:  # a busy database one round: the next one tries again
                log.exception("study heartbeat round failed")

    def pulse(self) -> list[int]:
        """One round: heartbeats for the live workers' trials, then Optuna fails the stale ones (and
        its callback queues their retries).  The trial numbers failed this round."""
        import optuna
        from optuna.trial import TrialState

        with self._lock:
            live = set(self.live)
        failed = []
        for frozen in self.storage.get_all_studies():
            study_id = self.storage.get_study_id_from_name(frozen.study_name)
            for t in self.storage.get_all_trials(study_id, deepcopy=False, states=(TrialState.RUNNING,)):
                # A trial whose worker is not (or not yet) known gets one heartbeat, so that it goes
                # stale after the grace period unless a live worker claims it by then.
                if t.user_attrs.get("worker") in live or t._trial_id not in self.beaten:
                    self.storage.record_heartbeat(t._trial_id)
                    self.beaten.add(t._trial_id)
            study = optuna.load_study(study_name=frozen.study_name, storage=self.storage)
            before = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,))}
            optuna.storages.fail_stale_trials(study)
            after = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,))}
            failed += sorted(after - before)
        if failed:
            log.warning("trials %s failed: their workers are gone; retries queued", failed)
            self.failed += failed
        return failed

    def state(self) -> dict:
        import optuna

        studies = {}
        for frozen in self.storage.get_all_studies():
            study_id = self.storage.get_study_id_from_name(frozen.study_name)
            trials = self.storage.get_all_trials(study_id, deepcopy=False)
            counts: dict[str, int] = {}
            for t in trials:
                counts[t.state.name] = counts.get(t.state.name, 0) + 1
            studies[frozen.study_name] = counts
        return {"url": self.url, "optuna": optuna.__version__, "studies": studies, "stale_failed": list(self.failed),
                "workers_alive": sorted(self.live)}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.server.stop(grace=1)
        self._watcher.close()


def build(rt, config) -> StudyServer:
    """The study server as a service (python -m trainer_svc.study)."""
    a = rt.args
    return StudyServer(a.db, rt.bus, host=a.host, port=a.port, advertise=a.advertise or None)
