fn main() {
    println!("trainer: not yet");
}
