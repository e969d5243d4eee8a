//! Any text given to the OBJ reader must give objects or an error.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = bodyport::model::obj::fuzz_obj(text);
    }
});
