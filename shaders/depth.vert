#version 330
// Depth of the fitted (not exaggerated) mesh as the camera sees it.
uniform mat4 model_to_clip;
in vec3 position;
void main() {
    gl_Position = model_to_clip * vec4(position, 1.0);
}
