//! The fuzz targets' bodies (`bpc_drivers::fuzzing`) on stable, in every CI run: cargo-fuzz
//! needs nightly and runs only in `ci/fuzz.sh`, so without this the decoders' "never panics,
//! round-trips" properties would be checked only when someone fuzzes by hand.
//!
//! Per target, in order: every committed seed (`drivers/fuzz/seeds/<target>/`), every
//! regression (`drivers/fuzz/regressions/<target>/`: inputs that once failed, kept so they never
//! fail again), then seeded random inputs and seeded mutations of the seeds (bit flips, byte
//! changes from a small dictionary of the protocols' separators, insertions, deletions,
//! duplications, splices). Everything is seeded, so a failure reproduces; the failing input is
//! printed with the file to add it to. A few thousand inputs per target: well under a second.

use std::path::{Path, PathBuf};

use bpc_drivers::fuzzing::TARGETS;

/// Random inputs per target.
const RANDOM_INPUTS: usize = 2_000;
/// Mutated seeds per target.
const MUTATED_INPUTS: usize = 20_000;

/// Bytes the protocols give meaning to, for mutations to insert.
const DICTIONARY: &[u8] = b"\n\r =,#.:+-_?!()RPWEKBLMXV0123456789\x00\x7f\xb5\xff";

/// SplitMix64: small, seeded, well mixed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
}

fn fuzz_dir(what: &str, target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz")
        .join(what)
        .join(target)
}

/// The files of a directory, sorted by name; none when it does not exist.
fn inputs(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<(String, Vec<u8>)> = entries
        .map(|e| e.expect("a readable directory entry").path())
        .filter(|p| p.is_file())
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            (p.display().to_string(), bytes)
        })
        .collect();
    files.sort();
    files
}

/// One to four mutations of `input`, splicing from `seeds`.
fn mutate(rng: &mut Rng, input: &[u8], seeds: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(v.len() + 1);
        match rng.below(7) {
            0 if !v.is_empty() => {
                let i = at.min(v.len() - 1);
                v[i] ^= 1 << rng.below(8);
            }
            1 if !v.is_empty() => {
                let i = at.min(v.len() - 1);
                v[i] = rng.byte();
            }
            2 => v.insert(at, DICTIONARY[rng.below(DICTIONARY.len())]),
            3 if !v.is_empty() => {
                let i = at.min(v.len() - 1);
                let n = 1 + rng.below((v.len() - i).min(8));
                v.drain(i..i + n);
            }
            4 if !v.is_empty() => {
                let i = at.min(v.len() - 1);
                let n = 1 + rng.below((v.len() - i).min(16));
                let chunk = v[i..i + n].to_vec();
                let to = rng.below(v.len() + 1);
                v.splice(to..to, chunk);
            }
            5 => {
                let other = &seeds[rng.below(seeds.len())].1;
                let from = rng.below(other.len() + 1);
                v.truncate(at);
                v.extend_from_slice(&other[from..]);
            }
            _ => {
                let i = at.min(v.len());
                let n = rng.below(9);
                let digits: Vec<u8> = (0..n).map(|_| b'0' + rng.below(10) as u8).collect();
                v.splice(i..i, digits);
            }
        }
    }
    v
}

/// Run `body` on `input`; on a panic, fail with the input and where to keep it.
fn run(target: &str, body: fn(&[u8]) -> usize, what: &str, input: &[u8]) -> usize {
    std::panic::catch_unwind(|| body(input)).unwrap_or_else(|_| {
        panic!(
            "fuzz body `{target}` failed on {what}: {:?} (bytes {input:02x?}); once fixed, keep the \
             input as a file in drivers/fuzz/regressions/{target}/",
            String::from_utf8_lossy(input)
        )
    })
}

/// Inputs run, and decoded values checked: over the seeds and regressions, over the rest.
fn exercise(target: &str, body: fn(&[u8]) -> usize, seed: u64) -> (usize, usize, usize) {
    let seeds = inputs(&fuzz_dir("seeds", target));
    assert!(
        seeds.len() >= 3,
        "{target}: the seed corpus drivers/fuzz/seeds/{target}/ has {} files",
        seeds.len()
    );
    let (mut count, mut from_seeds, mut checked) = (0, 0, 0);
    for (name, bytes) in seeds
        .iter()
        .chain(&inputs(&fuzz_dir("regressions", target)))
    {
        from_seeds += run(target, body, name, bytes);
        count += 1;
    }
    let mut rng = Rng(seed);
    for i in 0..RANDOM_INPUTS {
        let len = rng.below(if i % 2 == 0 { 32 } else { 300 });
        // Half of them printable, so the text parsers get past their first check.
        let input: Vec<u8> = (0..len)
            .map(|_| {
                if i % 4 < 2 {
                    rng.byte()
                } else {
                    DICTIONARY[rng.below(DICTIONARY.len())].max(b' ')
                }
            })
            .collect();
        checked += run(
            target,
            body,
            &format!("random input {i} (seed {seed})"),
            &input,
        );
        count += 1;
    }
    for i in 0..MUTATED_INPUTS {
        let base = &seeds[i % seeds.len()].1;
        let input = mutate(&mut rng, base, &seeds);
        checked += run(
            target,
            body,
            &format!("mutation {i} of {} (seed {seed})", seeds[i % seeds.len()].0),
            &input,
        );
        count += 1;
    }
    (count, from_seeds, checked)
}

#[test]
fn every_fuzz_body_holds_on_its_seeds_regressions_and_seeded_random_and_mutated_inputs() {
    // The panics the bodies raise on purpose are caught and reported with their input.
    std::panic::set_hook(Box::new(|info| eprintln!("{info}")));
    for (k, (target, body)) in TARGETS.iter().enumerate() {
        let (n, from_seeds, checked) = exercise(target, *body, 0x5EED_0000 + k as u64);
        eprintln!(
            "{target}: {n} inputs, {from_seeds} values checked from the seeds, {checked} from the \
             random and mutated inputs"
        );
        // The inputs reach the decoders: the seeds decode, and so do many mutations of them.
        assert!(
            from_seeds >= 3,
            "{target}: the seeds decode to {from_seeds} values"
        );
        assert!(
            checked >= MUTATED_INPUTS / 20,
            "{target}: only {checked} of the random and mutated inputs decoded"
        );
    }
}

#[test]
fn every_fuzz_target_of_the_cargo_fuzz_crate_has_a_body_and_seeds() {
    // The fuzz crate's targets and the stable bodies are the same five.
    let manifest =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/Cargo.toml"))
            .expect("drivers/fuzz/Cargo.toml");
    let bins: Vec<&str> = manifest
        .lines()
        .filter_map(|l| l.strip_prefix("name = \""))
        .filter_map(|l| l.strip_suffix('"'))
        .filter(|n| *n != "bpc-drivers-fuzz")
        .collect();
    let mut bodies: Vec<&str> = TARGETS.iter().map(|(n, _)| *n).collect();
    let mut bins_sorted = bins.clone();
    bodies.sort_unstable();
    bins_sorted.sort_unstable();
    assert_eq!(bins_sorted, bodies);
    for target in bins {
        let src = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("fuzz/fuzz_targets/{target}.rs")),
        )
        .expect("the target's source");
        assert!(
            src.contains(&format!("bpc_drivers::fuzzing::{target}(data)")),
            "drivers/fuzz/fuzz_targets/{target}.rs must call bpc_drivers::fuzzing::{target}"
        );
    }
}
