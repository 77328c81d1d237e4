#version 330
// Only the depth buffer is written.
void main() {
}
