//! Fuzzes the model-JSON reader: any bytes give a model or an error naming the field, never a
//! panic; a model that reads writes JSON that reads again.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = hmmlfm::model_file::parse_model("fuzz.json", data) {
        let again = hmmlfm::model_file::model_json(&model);
        hmmlfm::model_file::parse_model("again.json", again.as_bytes())
            .expect("a model that was read writes JSON that reads again");
    }
});
