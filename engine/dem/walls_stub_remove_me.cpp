// placeholder so the library has a source until walls.cpp lands
namespace silodyn::dem { void walls_placeholder() {} }
