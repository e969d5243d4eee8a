//! The files the viewer serves, embedded in the binary: the page, its
//! script, the one corrective driver (`docs/three-corrective-driver.js`) and
//! the vendored three.js modules. Nothing is read from disk or the network
//! at run time.

/// One embedded file.
pub struct Asset {
    /// URL path, starting with `/`.
    pub path: &'static str,
    /// `Content-Type` header value.
    pub mime: &'static str,
    /// The bytes.
    pub bytes: &'static [u8],
}

const JS: &str = "text/javascript; charset=utf-8";

macro_rules! vendor {
    ($rel:literal) => {
        Asset {
            path: concat!("/vendor/three/", $rel),
            mime: JS,
            bytes: include_bytes!(concat!("assets/vendor/three/", $rel)),
        }
    };
}

/// Every file the page may request (exact paths only).
pub static ASSETS: &[Asset] = &[
    Asset {
        path: "/",
        mime: "text/html; charset=utf-8",
        bytes: include_bytes!("assets/index.html"),
    },
    Asset {
        path: "/viewer.js",
        mime: JS,
        bytes: include_bytes!("assets/viewer.js"),
    },
    Asset {
        path: "/viewer.css",
        mime: "text/css; charset=utf-8",
        bytes: include_bytes!("assets/viewer.css"),
    },
    Asset {
        path: "/three-corrective-driver.js",
        mime: JS,
        bytes: include_bytes!("../../docs/three-corrective-driver.js"),
    },
    vendor!("build/three.module.js"),
    vendor!("build/three.core.js"),
    vendor!("examples/jsm/loaders/GLTFLoader.js"),
    vendor!("examples/jsm/utils/BufferGeometryUtils.js"),
    vendor!("examples/jsm/utils/SkeletonUtils.js"),
    vendor!("examples/jsm/controls/OrbitControls.js"),
    Asset {
        path: "/vendor/three/LICENSE",
        mime: "text/plain; charset=utf-8",
        bytes: include_bytes!("assets/vendor/three/LICENSE"),
    },
];

/// The embedded file at exactly `path`.
pub fn find(path: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|a| a.path == path)
}
