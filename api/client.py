"""A small client of the REST API for the CLI (``sdre-tune studies ...``).

Errors come back as ``ClientError`` with one line: the service's own ``detail`` for a 4xx,
or what went wrong reaching it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from api.settings import Settings

if TYPE_CHECKING:
    import httpx


class ClientError(Exception):
    """A request failed; the message is one line. ``status``: the HTTP status (None when
    the service was not reached); ``retry_after``: its ``Retry-After`` seconds, if any."""

    def __init__(self, message: str, status: int | None = None, retry_after: float | None = None):
        super().__init__(message)
        self.status = status
        self.retry_after = retry_after


class Client:
    """Talks to the service at ``base_url``; sends ``token`` as a bearer token if given."""

    def __init__(self, base_url: str, token: str | None = None) -> None:
        self.base_url = base_url.rstrip("/")
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        if not self.base_url.startswith(("http://", "https://")):
            raise ClientError(f"service URL must start with http:// or https://: {self.base_url}")
        # httpx on first use: every sdre-tune command imports this module, few talk to the
        # service (0.07 s a start).
        import httpx

        self._http = httpx.Client(base_url=self.base_url + "/api/v1", headers=headers, timeout=60)

    @classmethod
    def from_settings(cls, settings: Settings) -> Client:
        """A client of ``settings.service_url`` with ``settings.token``."""
        return cls(settings.service_url, settings.token)

    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """One request; a ClientError for anything but a 2xx."""
        import httpx

        try:
            r = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise ClientError(f"cannot reach the service at {self.base_url}: {exc}") from None
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text.strip() or r.reason_phrase
            after = r.headers.get("retry-after")
            raise ClientError(
                f"the service answered {r.status_code}: {detail}",
                r.status_code,
                float(after) if after and after.isdigit() else None,
            )
        return r

    def json(self, method: str, path: str, **kwargs: Any) -> Any:
        """A request whose answer is JSON."""
        return self.request(method, path, **kwargs).json()
