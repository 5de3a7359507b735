"""Publishing models and datasets: an embedded local hub by default, the Hugging Face Hub on request.

Local hub (no network): a folder is copied into the Hugging Face cache layout,
``$HF_HUB_CACHE/{models|datasets}--<org>--<name>/snapshots/<revision>/`` plus ``refs/main``, exactly
what a download leaves behind. ``ErraFinePolicy.from_pretrained("lab/erra-fine")`` then resolves the
repo id with ``HF_HUB_OFFLINE=1``. Datasets are also placed at ``$HF_LEROBOT_HOME/<repo_id>``, where
``LeRobotDataset("lab/erra-coarse-pairs")`` looks first. Clear it with ``erra-push --clear REPO_ID``
or by deleting those folders.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

REPO_TYPES = ("model", "dataset")


@dataclass(frozen=True)
class PushResult:
    repo_id: str
    repo_type: str
    revision: str
    snapshot: Path
    lerobot_home: Path | None = None
    url: str | None = None


# One path segment of a repo id: letters, digits, "-", "_" and "." inside, a letter or digit at both ends
# (the Hugging Face rule). "--" is refused as well: the cache folder joins namespace and name with "--".
_REPO_PART = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9._-]{0,94}[A-Za-z0-9])?")


def check_repo_id(repo_id: str) -> tuple[str, str]:
    """Validates a repo id before any path is built from it.

    Args:
        repo_id: ``namespace/name``.

    Returns:
        ``(namespace, name)``.

    Raises:
        ValueError: naming the problem, for anything but exactly one ``/`` between two plain names (no
            ``..``, no absolute path, no backslash, no ``--``), so nothing is ever written or deleted
            outside the hub folders.
    """
    if not isinstance(repo_id, str) or not repo_id:
        raise ValueError(f"repo id must look like 'namespace/name', got {repo_id!r}")
    parts = repo_id.split("/")
    if len(parts) != 2:
        raise ValueError(f"repo id must look like 'namespace/name' (exactly one '/'), got {repo_id!r}")
    for part in parts:
        if ".." in part or "--" in part or not _REPO_PART.fullmatch(part):
            raise ValueError(
                f"repo id {repo_id!r}: {part!r} is not a valid name (letters, digits, '-', '_', '.'; "
                "starting and ending with a letter or digit; no '..' or '--')"
            )
    return parts[0], parts[1]


def hub_cache() -> Path:
    from huggingface_hub import constants

    return Path(os.environ.get("HF_HUB_CACHE", constants.HF_HUB_CACHE))


def lerobot_home() -> Path:
    """Where ``LeRobotDataset(repo_id)`` looks first: LeRobot's ``HF_LEROBOT_HOME``, computed as
    ``lerobot.utils.constants`` computes it (importing LeRobot was most of a dataset push:
    docs/results/bench/bench_startup.md)."""
    from huggingface_hub import constants

    return Path(os.getenv("HF_LEROBOT_HOME", Path(constants.HF_HOME) / "lerobot")).expanduser()


def repo_cache_dir(repo_id: str, repo_type: str) -> Path:
    org, name = check_repo_id(repo_id)
    return hub_cache() / f"{repo_type}s--{org}--{name}"


def folder_revision(folder: Path) -> str:
    """A 40-hex content hash of a folder (stands in for the commit hash of a download)."""
    h = hashlib.sha1()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(folder)).encode())
        with path.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def publish_snapshot(stage: Path, repo_dir: Path) -> tuple[str, Path]:
    """Copies a staged folder into ``repo_dir/snapshots/<revision>`` (content-addressed, atomic) and points
    ``refs/main`` at it atomically; returns (revision, snapshot)."""
    revision = folder_revision(stage)
    snapshot = repo_dir / "snapshots" / revision
    if not snapshot.exists():
        _atomic_copytree(stage, snapshot)
    (repo_dir / "refs").mkdir(parents=True, exist_ok=True)
    ref_tmp = repo_dir / "refs" / ".main.tmp"
    ref_tmp.write_text(revision)
    os.replace(ref_tmp, repo_dir / "refs" / "main")
    return revision, snapshot


def _atomic_copytree(src: Path, dst: Path) -> None:
    """Copies ``src`` to ``dst`` so that ``dst`` is either absent or complete (never half-written)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", dir=dst.parent))
    try:
        shutil.copytree(src, tmp / "x", ignore=shutil.ignore_patterns(".cache", "training_state"))
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp / "x", dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def push_local(
    folder: str | Path, repo_id: str, repo_type: str = "model", card: str | None = None
) -> PushResult:
    """Publishes ``folder`` into the local hub (HF cache layout) and returns where it went."""
    check_repo_id(repo_id)
    folder = Path(folder)
    if repo_type not in REPO_TYPES:
        raise ValueError(f"repo_type must be one of {REPO_TYPES}, got {repo_type!r}")
    if not folder.is_dir():
        raise ValueError(f"nothing to push: {folder} is not a directory")
    if repo_type == "model" and not (folder / "config.json").exists():
        raise ValueError(
            f"{folder} is not a policy folder (no config.json); pass the pretrained_model directory"
        )
    if repo_type == "dataset" and not (folder / "meta" / "info.json").exists():
        raise ValueError(f"{folder} is not a LeRobot dataset (no meta/info.json)")
    with tempfile.TemporaryDirectory() as staging:
        stage = Path(staging) / "repo"
        shutil.copytree(folder, stage, ignore=shutil.ignore_patterns(".cache", "training_state"))
        if card is not None:
            (stage / "README.md").write_text(card)
        repo_dir = repo_cache_dir(repo_id, repo_type)
        revision, snapshot = publish_snapshot(stage, repo_dir)
        home = None
        if repo_type == "dataset":
            home = lerobot_home() / repo_id
            _atomic_copytree(stage, home)
    return PushResult(repo_id, repo_type, revision, snapshot, home)


def push_to_hub(
    folder: str | Path, repo_id: str, repo_type: str = "model", private: bool = True, card: str | None = None
) -> str:
    """The real upload (``HfApi.upload_folder``), private by default. Needs a token and network."""
    from huggingface_hub import HfApi, get_token

    check_repo_id(repo_id)
    token = get_token()
    if token is None:
        raise ValueError(
            "no Hugging Face token found (run `huggingface-cli login` or set HF_TOKEN); the local copy is kept"
        )
    if os.environ.get("HF_HUB_OFFLINE", "0") not in ("0", "", "false", "False"):
        raise ValueError("HF_HUB_OFFLINE is set: cannot reach the Hub; the local copy is kept")
    api = HfApi()
    try:
        api.create_repo(repo_id, repo_type=repo_type, private=private, exist_ok=True)
        with tempfile.TemporaryDirectory() as staging:
            stage = Path(staging) / "repo"
            shutil.copytree(folder, stage, ignore=shutil.ignore_patterns(".cache", "training_state"))
            if card is not None:
                (stage / "README.md").write_text(card)
            info = api.upload_folder(
                folder_path=str(stage), repo_id=repo_id, repo_type=repo_type, commit_message="erra-push"
            )
    except Exception as e:  # network or permission problems: keep what went wrong, never the token
        detail = _redact(f"{type(e).__name__}: {e}", token)
        raise ValueError(f"upload of {repo_id} failed ({detail}); the local copy is kept") from None
    return str(getattr(info, "commit_url", None) or f"https://huggingface.co/{repo_id}")


def _redact(text: str, token: str) -> str:
    """``text`` with the token (and anything shaped like a Hugging Face token) replaced by ``***``."""
    if token:
        text = text.replace(token, "***")
    return re.sub(r"hf_[A-Za-z0-9]{8,}", "***", text)


def clear_local(repo_id: str, repo_type: str = "model") -> list[Path]:
    """Removes a repo from the local hub (and, for a dataset, from ``$HF_LEROBOT_HOME``).

    Raises:
        ValueError: for an invalid repo id or repo type, before anything is deleted.
    """
    check_repo_id(repo_id)
    if repo_type not in REPO_TYPES:
        raise ValueError(f"repo_type must be one of {REPO_TYPES}, got {repo_type!r}")
    removed = []
    for path in (
        repo_cache_dir(repo_id, repo_type),
        lerobot_home() / repo_id if repo_type == "dataset" else None,
    ):
        if path is not None and path.exists():
            shutil.rmtree(path)
            removed.append(path)
    return removed
