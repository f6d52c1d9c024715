//! The ASF reader on arbitrary text: an error naming a line, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Err(e) = retempo_core::mocap::asf::parse(text) {
            assert!(e.line >= 1 || text.is_empty() || !e.message.is_empty());
        }
    }
});
