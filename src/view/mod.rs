//! `bodyport view`: a viewer page for an avatar, served on 127.0.0.1 from
//! files embedded in the binary (the page, three.js r187 vendored with its
//! MIT licence, and `docs/three-corrective-driver.js`, the one corrective
//! driver). A model is exported to memory with the options of `export`.

pub mod assets;
pub mod server;
pub mod source;

pub use server::Server;
pub use source::{ViewAvatar, ViewSource};

/// Open `url` in the desktop's browser (`xdg-open`, `open` on macOS),
/// without waiting and without failing: returns why it could not.
pub fn open_browser(url: &str) -> std::result::Result<(), String> {
    let cmd = if cfg!(target_os = "macos") {
        "open"
    } else {
        "xdg-open"
    };
    let child = std::process::Command::new(cmd)
        .arg(url)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .map_err(|e| format!("{cmd}: {e}"))?;
    // reap it whenever it ends
    std::thread::spawn(move || {
        let mut child = child;
        let _ = child.wait();
    });
    Ok(())
}
