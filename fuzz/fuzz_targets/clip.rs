//! Any bytes given to the clip reader (AMASS / Meshcapade npz) must give a
//! clip or an error; a clip must then sample without a panic.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(clip) = bodyport::motion::parse_clip(Path::new("fuzz.npz"), data) {
        let range = bodyport::motion::FrameRange::default();
        let _ = bodyport::motion::sample(&clip, range, None);
    }
});
