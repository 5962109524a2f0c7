"""A resumable request ledger: every paid-for model reply, keyed by what produced it.

SQLite file (one table ``replies``): ``key`` = SHA-256 of (endpoint model, prompt version,
prompt text, image bytes hash, generation settings), the reply text, HTTP status and time. A
reply is committed as soon as it arrives, so a build that is killed and restarted never sends
the same image x prompt again. Only successful replies are stored (a failed request is retried
by the next build).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any


def request_key(model: str, prompt_version: str, prompt: str, image_sha256: str, settings: dict[str, Any]) -> str:
    blob = json.dumps({"m": model, "v": prompt_version, "p": prompt, "i": image_sha256, "s": settings}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


class Ledger:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("CREATE TABLE IF NOT EXISTS replies (key TEXT PRIMARY KEY, text TEXT NOT NULL, status INTEGER, created REAL)")
        self._db.commit()

    def get(self, key: str) -> str | None:
        with self._lock:
            row = self._db.execute("SELECT text FROM replies WHERE key = ?", (key,)).fetchone()
        return None if row is None else str(row[0])

    def put(self, key: str, text: str, status: int = 200) -> None:
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO replies VALUES (?, ?, ?, ?)", (key, text, status, time.time()))
            self._db.commit()

    def __len__(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM replies").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            self._db.close()
