#version 330
in float flag;
out vec4 colour;
void main() {
    colour = vec4(flag, 0.0, 0.0, 1.0);
}
