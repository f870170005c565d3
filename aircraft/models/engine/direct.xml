<?xml version="1.0"?>
<!-- A thruster whose thrust is what its engine gives it. -->
<direct name="direct">
</direct>
