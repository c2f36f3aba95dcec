//! The live web viewer: static pages embedded in the binary (`server/ui/`), no build step. The
//! pages hold no data, so they answer without a token; their scripts call the JSON API with
//! the token the person enters.

use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::Router;

const VIEWER_HTML: &str = include_str!("../ui/viewer.html");
const RUNS_HTML: &str = include_str!("../ui/runs.html");
const VIEWER_JS: &str = include_str!("../ui/viewer.js");
const RUNS_JS: &str = include_str!("../ui/runs.js");
const CHART_JS: &str = include_str!("../ui/chart.js");
const STYLE_CSS: &str = include_str!("../ui/style.css");
const ICON_SVG: &str = include_str!("../ui/icon.svg");

/// Only this server's own scripts, styles and API; frames arrive as blobs.
const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; style-src 'self'; \
     img-src 'self' blob:; connect-src 'self'; base-uri 'none'; form-action 'none'; \
     frame-ancestors 'none'";

fn page(content_type: &'static str, body: &'static str) -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CONTENT_SECURITY_POLICY, CONTENT_SECURITY_POLICY),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
            // The pages change with the binary, and a stale script against a newer API helps
            // nobody.
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
}

pub(crate) fn router<S: Clone + Send + Sync + 'static>() -> Router<S> {
    let html = "text/html; charset=utf-8";
    let js = "text/javascript; charset=utf-8";
    Router::new()
        .route("/ui", get(move || async move { page(html, VIEWER_HTML) }))
        .route("/ui/", get(move || async move { page(html, VIEWER_HTML) }))
        .route(
            "/ui/runs",
            get(move || async move { page(html, RUNS_HTML) }),
        )
        .route(
            "/ui/viewer.js",
            get(move || async move { page(js, VIEWER_JS) }),
        )
        .route("/ui/runs.js", get(move || async move { page(js, RUNS_JS) }))
        .route(
            "/ui/chart.js",
            get(move || async move { page(js, CHART_JS) }),
        )
        .route(
            "/ui/style.css",
            get(|| async { page("text/css; charset=utf-8", STYLE_CSS) }),
        )
        .route(
            "/ui/icon.svg",
            get(|| async { page("image/svg+xml", ICON_SVG) }),
        )
}
