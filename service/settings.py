"""Service configuration from the environment (prefix ``CADRET_``), read by pydantic-settings.

Every setting has a default that works out of the box: the embedded default database
(``CAD_ROOT`` unset: the synthetic 3,049-model database generated into ``CACHE_DIR`` on first
start) and the shipped checkpoint ``checkpoints/default`` (when it is absent, a seeded,
freshly initialised encoder is written into the cache and the service says it is untrained).
Settings reach the routes through the ``SettingsDep`` dependency (service/routes/deps.py), never
an import-time singleton, so tests build apps with their own settings. This module does not
import FastAPI: the supervisor of `cadret serve` reads its settings before it starts the server
processes, and importing FastAPI there would delay every start (docs/benchmarks/service.md).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from cadret.paths import default_cache_dir

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINT = REPO_ROOT / "checkpoints" / "default"
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s [%(process)d]: %(message)s"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _default_processes() -> int:
    # one server process per core, at most 4: each has its own event loop and GIL, which serves
    # more requests than encoder threads on the same cores (docs/benchmarks/service.md)
    return max(1, min(4, _cores()))


class Settings(BaseSettings):
    """All service settings; environment variable = ``CADRET_`` + the upper-case field name."""

    model_config = SettingsConfigDict(
        env_prefix="CADRET_", extra="ignore", frozen=True, populate_by_name=True
    )

    cad_root: Path | None = Field(
        None, description="CAD folder (ShapeNet v1/v2 layout); unset: the embedded default database"
    )
    checkpoint: Path = Field(DEFAULT_CHECKPOINT, description="encoder checkpoint folder")
    cache_dir: Path = Field(default_factory=default_cache_dir, description="voxel/embedding caches, index")
    index_dir_override: Path | None = Field(
        None,
        validation_alias="CADRET_INDEX_DIR",
        description="index store folder (e.g. one written by `cadret index build --out`); "
        "default CACHE_DIR/index",
    )
    admin_token: SecretStr | None = Field(
        None, description="bearer token of the admin endpoints; unset: admin endpoints disabled"
    )
    admin_token_file: Path | None = Field(
        None,
        description="a file holding the admin token (Docker / compose secrets, "
        "/run/secrets/...), read once at start; instead of ADMIN_TOKEN, never with it",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="browser origins allowed to call the API (CORS; comma-separated or a JSON "
        "list, `*` for any); unset: no CORS headers, browsers keep other origins out",
    )
    max_snapshot_bytes: int = Field(
        4 * 1024**3, ge=1024,
        description="largest index snapshot `POST /index/snapshots` accepts (streamed to disk, "
        "not held in memory); MAX_BODY_BYTES bounds every other body",
    )
    allowed_roots: Annotated[list[Path], NoDecode] = Field(
        default_factory=list,
        description="folders under which an admin rebuild may read CADs and checkpoints "
        "(os.pathsep- or comma-separated, or a JSON list)",
    )
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    index_type: Literal["auto", "flat", "hnsw", "ivf"] = Field(
        "auto",
        description="FAISS index of a build; auto: exact (flat) up to 100,000 CADs, HNSW above "
        "(index.faiss_index.AUTO_FLAT_MAX, docs/benchmarks/scale.md)",
    )
    device: Literal["auto", "cpu", "cuda"] = Field(
        "cpu",
        description="where the encoder (and a GPU FAISS, when installed) runs for queries and "
        "index builds; cuda: the encoder in half precision; auto: cuda when torch sees a GPU",
    )
    catalog_check: Literal["background", "startup"] = Field(
        "background",
        description="when a start compares the stored index with the CAD folder's content; "
        "background: the store's version built from this folder and checkpoint answers at once and "
        "the folder is read after ready (a change starts a rebuild job, /health/ready says "
        "`catalog`); startup: read first, ready only with a current index (the start of a "
        "51,300-model catalog ~2-4 s slower)",
    )
    query_precision: Literal["auto", "float32", "bfloat16"] = Field(
        "auto",
        description="the number format of the query encoder on CPU (index embeddings stay "
        "float32); auto: bfloat16 where oneDNN runs it natively (AVX512-BF16 / AMX), ~1.4x "
        "faster at a request's few grids with a cosine >= 0.9999 to float32; else float32",
    )
    processes: int = Field(
        default_factory=_default_processes, ge=1, le=64,
        description="server processes of `cadret serve` (each loads the index and runs its own "
        "encoder workers; rebuilds reach every process through the index store)",
    )
    encoder_workers: int | None = Field(
        None, ge=0,
        description="encoder threads per process serving /retrieve (encoder calls that run side "
        "by side); 0: no thread, each process runs the encoder in its event loop's thread; "
        "unset: 0 when each process has at most one core, else the cores (at most 4) shared "
        "out among the processes",
    )
    torch_threads: int = Field(
        1, ge=1, description="torch threads of each encoder worker and of the index build"
    )
    faiss_threads: int = Field(1, ge=1)
    max_batch: int = Field(64, ge=1, description="most objects in one encoder call")
    max_wait_ms: float = Field(
        0.0, ge=0.0, le=1000.0,
        description="how long a free encoder worker waits for more requests when fewer than "
        "MAX_BATCH objects are queued (0: go at once; under load batches fill while workers run)",
    )
    max_body_bytes: int = Field(32 * 1024 * 1024, ge=1024)
    header_timeout_s: float = Field(
        10.0, gt=0.0, le=600.0,
        description="a connection whose request headers are not complete this long after it "
        "opened or after its previous response is closed (slow or silent clients)",
    )
    body_timeout_s: float = Field(
        30.0, gt=0.0, le=3600.0,
        description="a request whose body has not fully arrived this long after its headers "
        "gets a 408 and its connection is closed",
    )
    drain_s: float = Field(
        1.0, ge=0.0, le=60.0,
        description="on SIGTERM each server process keeps accepting this long, /health/ready "
        "answering 503 and every response closing its connection, so that connections already "
        "queued are served and balancers move away, before it stops listening",
    )
    shutdown_grace_s: float = Field(
        15.0, gt=0.0, le=300.0,
        description="after it stops listening, a process waits at most this long for its "
        "requests in flight, then cancels those left (a stalled upload; a 503 shutting_down) and exits; with the drain "
        "and the app's own shutdown within compose's stop_grace_period (service/supervisor.py)",
    )
    max_objects: int = Field(64, ge=1, le=4096)
    max_points: int = Field(1_000_000, ge=1)
    # fewer points than this inside a query box is a 422: too little to recognise anything
    min_points: int = Field(20, ge=1)
    max_top_k: int = Field(100, ge=1, le=10_000)
    default_db_count: int = Field(3049, ge=1, description="size of the embedded default database")
    default_db_seed: int = Field(0, description="seed of the embedded default database")
    default_checkpoint_seed: int = Field(0, description="seed of the untrained fallback encoder")
    validate_probes: int = Field(64, ge=1, description="CADs probed when validating a rebuild")
    embed_batch: int = Field(64, ge=1, description="batch size when embedding the database")
    log_level: str = "info"
    access_log: bool = Field(
        False,
        description="log one line per HTTP request (uvicorn's access log); off by default: "
        "/metrics counts every request by route and status, and the line costs CPU on every "
        "request (docs/benchmarks/service.md)",
    )
    otel: bool = Field(
        False,
        description="FastAPI's native OpenTelemetry instrumentation (traces, metrics and logs to "
        "the globally configured OpenTelemetry providers); off by default: /metrics serves "
        "Prometheus, and with it on FastAPI looks for configured providers on every request "
        "(docs/benchmarks/service.md)",
    )
    serve_session: str | None = Field(
        None,
        description="set by `cadret serve` for its processes: processes of one session share the "
        "index store, follow its CURRENT and adopt it when they restart",
    )
    follow_interval_s: float = Field(
        1.0, gt=0.0, le=60.0, description="how often a process of a session checks the store's CURRENT"
    )

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value):
        # commas only: an origin holds a colon (os.pathsep)
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                import json

                return json.loads(text)
            return [p.strip().rstrip("/") for p in text.split(",") if p.strip()]
        return value

    @field_validator("allowed_roots", mode="before")
    @classmethod
    def _split_roots(cls, value):
        if isinstance(value, str):
            text = value.strip()
            if not text:
                return []
            if text.startswith("["):
                import json

                return json.loads(text)
            parts = [p for chunk in text.split(",") for p in chunk.split(os.pathsep)]
            return [p.strip() for p in parts if p.strip()]
        return value

    @model_validator(mode="after")
    def _read_admin_token_file(self) -> Settings:
        # read here, once: every consumer keeps reading `admin_token` alone
        if self.admin_token_file is None:
            return self
        if self.admin_token is not None:
            raise ValueError("CADRET_ADMIN_TOKEN and CADRET_ADMIN_TOKEN_FILE are both set: set one")
        try:
            token = self.admin_token_file.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"CADRET_ADMIN_TOKEN_FILE {self.admin_token_file}: cannot read it ({exc})") from None
        if not token or "\n" in token:
            raise ValueError(f"CADRET_ADMIN_TOKEN_FILE {self.admin_token_file}: expected the token "
                             "alone on one line")
        object.__setattr__(self, "admin_token", SecretStr(token))  # the model is frozen
        return self

    @property
    def workers_per_process(self) -> int:
        """Returns the encoder workers of each process (``encoder_workers``, or the default)."""
        if self.encoder_workers is not None:
            return self.encoder_workers
        per_process = min(4, _cores()) // self.processes
        # a process with one core runs the encoder in its loop's thread: handing each batch to
        # a thread and back costs more than it overlaps (docs/benchmarks/service.md)
        return 0 if per_process <= 1 else per_process

    @property
    def jobs_dir(self) -> Path:
        """Returns the folder of the rebuild jobs' state files (shared by a session's processes)."""
        return self.cache_dir / "jobs"

    @property
    def index_dir(self) -> Path:
        """Returns the folder of the persisted index store."""
        return self.index_dir_override or self.cache_dir / "index"

    @property
    def default_db_dir(self) -> Path:
        """Returns the folder of the embedded default database."""
        return self.cache_dir / f"default-db-{self.default_db_count}-seed{self.default_db_seed}"
