//! A config file's text, as `gazepilot check-config` reads it: parsed, then validated.
#![no_main]

use std::path::Path;

use gazepilot::bus::Validate;
use gazepilot::config::Config;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(config) = Config::parse(text, Path::new("fuzz.toml")) {
        if let Err(issues) = config.validate() {
            for issue in issues.iter() {
                let _ = issue.to_string();
            }
        }
    }
});
