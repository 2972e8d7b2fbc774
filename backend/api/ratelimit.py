"""Login rate limiting with the ``limits`` library: per e-mail and per client address, moving window.

Only failed attempts count.  In-memory for one API process (embedded); on Redis when the queue is Redis,
so that several API processes share the counts.
"""

from __future__ import annotations

import math
import time

from limits import RateLimitItemPerMinute, storage, strategies


class LoginLimiter:
    def __init__(self, failures_per_minute: int, redis_url: str | None = None) -> None:
        store = storage.RedisStorage(redis_url) if redis_url else storage.MemoryStorage()
        self._limiter = strategies.MovingWindowRateLimiter(store)
        self._per_email = RateLimitItemPerMinute(failures_per_minute)
        self._per_client = RateLimitItemPerMinute(4 * failures_per_minute)

    def _keys(self, email: str, client: str):
        return ((self._per_email, ("login-email", email)), (self._per_client, ("login-client", client)))

    def blocked_for(self, email: str, client: str) -> int:
        """0 when a login may be tried now, else the seconds until it may."""
        blocked, wait = False, 0.0
        for item, key in self._keys(email, client):
            if not self._limiter.test(item, *key):
                blocked = True
                wait = max(wait, self._limiter.get_window_stats(item, *key).reset_time - time.time())
        return max(1, int(math.ceil(wait))) if blocked else 0

    def failed(self, email: str, client: str) -> None:
        for item, key in self._keys(email, client):
            self._limiter.hit(item, *key)
