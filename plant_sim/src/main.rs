fn main() {
    println!("plant_sim: not yet");
}
