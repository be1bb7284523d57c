//! Fuzzes the model-JSON reader: any bytes give a model or an error naming the field, never a
//! panic; a model that reads writes JSON that reads again.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = lfm_kernel::io::parse_model("fuzz.json", data) {
        let again = lfm_kernel::io::model_json(&model);
        lfm_kernel::io::parse_model("again.json", again.as_bytes())
            .expect("a model that was read writes JSON that reads again");
    }
});
