# What `cmake --install` puts where (prefix /usr in the package, /usr/local by default), and the .deb CPack makes
# of it (issue 27): `cpack -G DEB` in a build folder → astrocal_<version>_amd64.deb. The package holds the two
# programs, their man pages (help2man, from their --help), the systemd unit (installed disabled), the example
# config (a conffile), the Python station example with its stubs; its Depends are the shared libraries the
# programs link (dpkg-shlibdeps); its postinst makes the system user `astrocal`.
include(GNUInstallDirs)
install(CODE "set(ASTROCAL_SOURCE_DIR \"${PROJECT_SOURCE_DIR}\")\nset(ASTROCAL_BINARY_DIR \"${PROJECT_BINARY_DIR}\")"
        COMPONENT server)

# The units, naming the program where this install puts it (deploy/'s name /usr/local/bin, for an install by
# hand): written at install time, when the prefix is known (/usr in the package).
install(CODE [[
  foreach(unit IN ITEMS astrocal-server.service cluster/astrocal-server@.service)
    file(READ "${ASTROCAL_SOURCE_DIR}/deploy/${unit}" text)
    string(REPLACE "/usr/local/bin/astrocal-server" "${CMAKE_INSTALL_PREFIX}/bin/astrocal-server" text "${text}")
    get_filename_component(name "${unit}" NAME)
    file(WRITE "${ASTROCAL_BINARY_DIR}/package/${name}" "${text}")
  endforeach()
]] COMPONENT server)
install(FILES ${PROJECT_BINARY_DIR}/package/astrocal-server.service ${PROJECT_BINARY_DIR}/package/astrocal-server@.service
        DESTINATION lib/systemd/system COMPONENT server)
# The example config where the unit reads it: /etc, whatever the prefix (a conffile of the package).
install(FILES ${PROJECT_SOURCE_DIR}/deploy/astrocal-server.json DESTINATION /etc COMPONENT server)
install(PROGRAMS ${PROJECT_SOURCE_DIR}/deploy/make-token.sh DESTINATION ${CMAKE_INSTALL_DATADIR}/astrocal
        RENAME astrocal-make-token COMPONENT server)
# The REST port's OpenAPI description (server/CMakeLists.txt's astrocal_openapi), for integrators offline.
install(FILES ${PROJECT_BINARY_DIR}/openapi.json DESTINATION ${CMAKE_INSTALL_DATADIR}/astrocal COMPONENT server)

# The Python station example and its stubs (proto/CMakeLists.txt's astrocal_python_stubs).
install(PROGRAMS ${PROJECT_SOURCE_DIR}/client/examples/station.py DESTINATION ${CMAKE_INSTALL_DATADIR}/astrocal/python
        COMPONENT client)
if(TARGET astrocal_python_stubs)
  install(DIRECTORY ${PROJECT_BINARY_DIR}/proto/python/astrocal ${PROJECT_BINARY_DIR}/proto/python/google
          DESTINATION ${CMAKE_INSTALL_DATADIR}/astrocal/python COMPONENT client FILES_MATCHING PATTERN "*.py")
endif()

# Man pages from the programs' own --help and --version (help2man, a Debian package).
# Not in a sanitizer's or the fuzzers' build: a package is made of a release build, and an instrumented program
# run at build time would have its leak report (of the libraries' singletons) fail the build.
find_program(ASTROCAL_HELP2MAN help2man)
if(ASTROCAL_HELP2MAN AND NOT CMAKE_CXX_FLAGS MATCHES "sanitize" AND NOT ASTROCAL_BUILD_FUZZERS)
  set(pages)
  foreach(program IN ITEMS astrocal astrocal-server)
    set(page ${PROJECT_BINARY_DIR}/package/${program}.1)
    if(program STREQUAL "astrocal")
      set(what "the calibration command line: stream, watch, get, solve, simulate, report")
    else()
      set(what "the calibration service for strapdown astro-inertial units (gRPC and REST)")
    endif()
    add_custom_command(OUTPUT ${page}
      COMMAND ${ASTROCAL_HELP2MAN} --no-info --no-discard-stderr --name=${what} --output=${page} $<TARGET_FILE:${program}>
      DEPENDS ${program}
      COMMENT "Man page of ${program} (help2man)"
      VERBATIM)
    list(APPEND pages ${page})
  endforeach()
  add_custom_target(astrocal_man_pages ALL DEPENDS ${pages})
  install(FILES ${pages} DESTINATION ${CMAKE_INSTALL_MANDIR}/man1 COMPONENT client)
elseif(NOT ASTROCAL_HELP2MAN)
  message(STATUS "help2man not found: no man pages (deploy/install-deps.sh installs it)")
endif()

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME astrocal)
set(CPACK_PACKAGE_VENDOR "astrocal")
set(CPACK_PACKAGE_CONTACT "astrocal maintainers <astrocal@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "${PROJECT_DESCRIPTION}")
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)  # astrocal_<version>_<arch>.deb
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)   # Depends: the packages of the shared libraries the programs link
set(CPACK_DEBIAN_PACKAGE_DEPENDS "adduser, openssl")  # postinst's user; make-token's digests
set(CPACK_DEBIAN_PACKAGE_RECOMMENDS "python3-grpcio, python3-protobuf")  # the Python station example
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
    ${PROJECT_SOURCE_DIR}/deploy/package/postinst ${PROJECT_SOURCE_DIR}/deploy/package/prerm
    ${PROJECT_SOURCE_DIR}/deploy/package/postrm ${PROJECT_SOURCE_DIR}/deploy/package/conffiles)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
include(CPack)
