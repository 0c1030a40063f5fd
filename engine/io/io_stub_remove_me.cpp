namespace silodyn::io { void io_placeholder() {} }
