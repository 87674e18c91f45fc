add_executable(rigloc main.cc)
target_link_libraries(rigloc PRIVATE rigloc::sim rigloc::localizer rigloc::eval rigloc::mapping
                      rigloc::credentials)
