"""The browser-test set-up itself: the system Chromium drives a real `genulab serve`, and it cannot reach the
network (the API's /docs page asks a CDN for Swagger UI; that request must fail on this machine)."""

from __future__ import annotations


def test_chromium_opens_the_api_docs_and_reaches_no_other_host(service, watched_page):
    page, watch = watched_page
    response = page.goto(service.base_url + "/docs")
    assert response is not None and response.status == 200
    assert "genulab" in page.title() and "Swagger UI" in page.title(), page.title()
    health = page.evaluate("() => fetch('/api/health').then(r => r.json())")
    assert health["status"] == "ok", health
    # /docs loads its script from a CDN: the browser tried, and the request never resolved
    page.wait_for_load_state("load")
    assert watch.external_requests, (watch.failed_requests, "the CDN request of /docs did not fail")
    assert all("127.0.0.1" not in url for url in watch.external_requests)
    assert page.evaluate("() => typeof window.SwaggerUIBundle") == "undefined"
