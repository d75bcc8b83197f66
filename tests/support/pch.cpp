// The source of a precompiled-header target (tests/CMakeLists.txt): its header is the product.
