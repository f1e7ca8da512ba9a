//! Any bytes as a recording, read as `anthrob replay` and `anthrob report` read one: opened,
//! every message streamed and decoded, the replay's view built. It must end in a value or an
//! error: a panic, an abort (an allocation the file cannot back) or a hang is a finding.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(reading) = recording::Reading::open(data) {
        for m in reading.stream() {
            let Ok(m) = m else { break };
            let _ = m.message();
        }
        let _ = recording::replay::Recorded::read(&reading);
    }
});
