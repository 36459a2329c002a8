"""Settings read from files and lists: CADRET_ADMIN_TOKEN_FILE (Docker / compose secrets) and
CADRET_CORS_ORIGINS."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from service.settings import Settings


def test_admin_token_file(tmp_path, monkeypatch):
    secret = tmp_path / "cadret_admin_token"
    secret.write_text("s3cret-from-file\n")
    monkeypatch.setenv("CADRET_ADMIN_TOKEN_FILE", str(secret))
    monkeypatch.delenv("CADRET_ADMIN_TOKEN", raising=False)
    assert Settings(cache_dir=tmp_path).admin_token.get_secret_value() == "s3cret-from-file"

    monkeypatch.setenv("CADRET_ADMIN_TOKEN", "plain")
    with pytest.raises(ValidationError, match="both set"):
        Settings(cache_dir=tmp_path)
    monkeypatch.delenv("CADRET_ADMIN_TOKEN")
    for content in ("", "\n", "two\nlines\n"):
        secret.write_text(content)
        with pytest.raises(ValidationError, match="CADRET_ADMIN_TOKEN_FILE"):
            Settings(cache_dir=tmp_path)
    monkeypatch.setenv("CADRET_ADMIN_TOKEN_FILE", str(tmp_path / "missing"))
    with pytest.raises(ValidationError, match="cannot read it"):
        Settings(cache_dir=tmp_path)


def test_admin_token_file_guards_the_admin_endpoints(make_client, tmp_path):
    secret = tmp_path / "token"
    secret.write_text("from-the-file\n")
    client = make_client(admin_token_file=secret)
    assert client.get("/index/versions").status_code == 401
    assert client.get("/index/versions", headers={"Authorization": "Bearer from-the-file"}).status_code == 200


def test_cors_origins(tmp_path, monkeypatch):
    monkeypatch.setenv("CADRET_CORS_ORIGINS", "https://viewer.example, http://localhost:5173/")
    assert Settings(cache_dir=tmp_path).cors_origins == ["https://viewer.example", "http://localhost:5173"]
    monkeypatch.setenv("CADRET_CORS_ORIGINS", '["*"]')
    assert Settings(cache_dir=tmp_path).cors_origins == ["*"]
    monkeypatch.delenv("CADRET_CORS_ORIGINS")
    assert Settings(cache_dir=tmp_path).cors_origins == []
