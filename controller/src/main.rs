fn main() {
    println!("controller: not yet");
}
